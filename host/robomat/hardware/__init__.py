"""robomat.hardware."""
