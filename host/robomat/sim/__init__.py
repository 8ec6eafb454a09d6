"""The N-node firmware simulation: N copies of the element firmware (the C of
``firmware/core``) on a simulated UART chain, the host attached to node 0's base port.
See :mod:`robomat.sim.chain` for the harness API and :mod:`robomat.sim.links` for the wire
model and fault injection."""

from .chain import Chain, SimTimeout, SolveResult, solve
from .links import LinkFaults, Wire

__all__ = ["Chain", "SolveResult", "SimTimeout", "LinkFaults", "Wire", "solve"]
