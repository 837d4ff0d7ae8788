"""depthstream.evaluation."""
