"""depthstream.reconstruction."""
