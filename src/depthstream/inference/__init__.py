"""depthstream.inference."""
