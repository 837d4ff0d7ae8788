"""depthstream.data."""
