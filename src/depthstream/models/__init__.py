"""depthstream.models."""
