"""depthstream.models.bottlenecks."""
