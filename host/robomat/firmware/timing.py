"""How long the firmware's link and node take to decide things, derived from its constants.

One place for the arithmetic, so no wait on the host is a number typed beside the C: the
retransmission timer (``RM_LINK_RTO_*`` in rm_link.h: the first timeout, doubled on every
expiry up to the maximum) and the node's counts of tries (``RM_NODE_TIP_TRIES``,
``RM_NODE_SILENCE_US`` in rm_node.h) are read from the compiled core itself.

- :func:`tip_down_us`: a node with nothing on its tip port knows it is the tip once its
  handshake has timed out ``RM_NODE_TIP_TRIES`` times: 0.1 + 0.2 + 0.4 + 0.8 = 1.5 s after
  it booted (or at once, if it was assigned later than that).
- :func:`lost_after_us`: a neighbour that stops answering is reported lost once its port
  has been silent for ``RM_NODE_SILENCE_US`` (5 s; live neighbours send heartbeats).
- :func:`ik_watchdog_us`: node 0 gives a pass pair up after that silence plus the pass's
  own time, so only a dead node (already reported) ends a solve as aborted.
- :func:`enumeration_limit_us`: the host's backstop for ENUM_COUNT: the tip's decision
  plus, per hop, the silence after which a lost neighbour is reported (then a
  FAULT_REPORT names it, and the count comes back short, long before the backstop).
"""

from __future__ import annotations

from .._native import load

__all__ = ["rto_schedule_us", "tip_down_us", "lost_after_us", "ik_watchdog_us",
           "enumeration_limit_us"]


def rto_schedule_us(tries: int, first_us: int | None = None) -> list[int]:
    """The retransmission timeouts of ``tries`` expiries in a row, starting from
    ``first_us`` (default: the RTO before any RTT sample), doubled up to the maximum."""
    lib = load().lib
    rto = int(lib.RM_LINK_RTO_INIT_US if first_us is None else first_us)
    out = []
    for _ in range(tries):
        rto = min(max(rto, int(lib.RM_LINK_RTO_MIN_US)), int(lib.RM_LINK_RTO_MAX_US))
        out.append(rto)
        rto *= 2
    return out


def tip_down_us() -> int:
    """From boot: when a node with no neighbour on its tip port knows it is the tip."""
    return sum(rto_schedule_us(int(load().lib.RM_NODE_TIP_TRIES)))


def lost_after_us() -> int:
    """How long a neighbour that stops answering takes to be reported lost: the silence
    ``RM_NODE_SILENCE_US`` (a live one sends a HEARTBEAT every ``RM_NODE_HEARTBEAT_US``)."""
    return int(load().lib.RM_NODE_SILENCE_US)


def ik_watchdog_us(n: int) -> int:
    """Node 0's backstop for one pass pair of an n-node solve (rm_node_tick)."""
    lib = load().lib
    hops = min(n, int(lib.RM_NODE_IK_HOPS_MAX))
    return int(lib.RM_NODE_SILENCE_US + lib.RM_NODE_IK_PASS_US
               + hops * lib.RM_NODE_IK_HOP_RTOS * lib.RM_LINK_RTO_MAX_US)


def enumeration_limit_us(n: int) -> int:
    """The host's backstop for ENUM_COUNT on an n-node chain (see the module docstring)."""
    return tip_down_us() + n * lost_after_us()
