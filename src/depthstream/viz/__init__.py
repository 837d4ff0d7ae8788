"""depthstream.viz."""
