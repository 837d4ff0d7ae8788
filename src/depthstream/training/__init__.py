"""depthstream.training."""
