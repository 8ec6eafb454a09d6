"""The float reference: kinematics, the centralized and distributed IK, the named goal
configurations and the thermistor curve, against which the fixed-point firmware is held.
It imports nothing of robomat but the base (docs/architecture.md)."""
