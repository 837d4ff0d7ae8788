"""depthstream.data.formats."""
