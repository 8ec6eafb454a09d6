"""Production's side of a beam: the client :class:`~robomat.hardware.beam.Beam` over a byte
stream, the RX-64 servos and tendons, the flashing client and the calibration file format.
Nothing here imports :mod:`robomat.sim` (docs/architecture.md; `make lint` checks it)."""
