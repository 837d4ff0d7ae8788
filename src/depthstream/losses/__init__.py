"""depthstream.losses."""
