"""robomat.reference."""
