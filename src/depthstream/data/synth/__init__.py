"""depthstream.data.synth."""
