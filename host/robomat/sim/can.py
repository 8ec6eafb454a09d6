"""The CAN transport of the simulated beam (``robomat sim --bus can``).

All nodes share one CAN bus instead of a chain of point-to-point UARTs. The firmware core
is the same: each node's link layer (``rm_link``: frames, CRC, acks, retransmission) runs
unchanged, and the board's link driver carries its bytes in CAN data frames of up to 8
bytes. A frame's 29-bit identifier says who sent it and which way it goes:

    id = 0x1000000 | (sender + 1) << 1 | direction     (sender -1 = the host,
                                                         direction 0 = toward the tip)

so the receiver filter of node j accepts ``(j - 1, toward tip)`` and ``(j + 1, toward
base)``, and lower node indices win arbitration.

Every frame goes through python-can's ``virtual`` interface. That interface copies each
frame to every bus object on the channel (measured: 100 objects on one channel deliver
about 1,000 frames/s) and does not cross processes, so one bus object per node would not
scale. Here the whole beam is one simulated segment with exactly two bus objects: the
nodes' transmitters share one, and the scheduler owns the other and dispatches every frame
it receives by identifier to the wire model of its destination. The bus itself is a shared
medium: frames are serialised in the order they are queued, each taking its worst-case
stuffed length (an extended data frame of d bytes: 67 + 8 d bits + (54 + 8 d - 1) // 4
stuff bits, 160 bits for 8 bytes) at ``bitrate`` (default 500 kbit/s).
"""

from __future__ import annotations

import atexit
import itertools
from typing import Any

import can

from ..errors import InputError
from .links import LinkFaults, Wire

__all__ = ["CanBus", "CanWire", "can_id", "frame_bits", "install"]

ID_BASE = 0x1000000
DEFAULT_BITRATE = 500_000
_channels = itertools.count()


def frame_bits(dlc: int) -> int:
    """Worst-case bits of an extended-id CAN data frame with ``dlc`` data bytes."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"CAN data length must be 0..8 bytes, got {dlc}")
    return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4


def can_id(wire_name: str) -> int:
    """Identifier of the frames on wire ``"a>b"`` (a, b node indices or ``host``)."""
    src, dst = wire_name.split(">")
    s = -1 if src == "host" else int(src)
    d = -1 if dst == "host" else int(dst)
    direction = 0 if d > s else 1
    return ID_BASE | (s + 1) << 1 | direction


class CanBus:
    """One simulated CAN segment (see the module docstring)."""

    def __init__(self, bitrate: int = DEFAULT_BITRATE, channel: str | None = None) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be > 0 bit/s, got {bitrate}")
        self.bitrate = bitrate
        self.bit_us = 1e6 / bitrate
        self.channel = channel or f"robomat-can-{next(_channels)}"
        self.tx = can.Bus(interface="virtual", channel=self.channel,
                          receive_own_messages=False)
        self.rx = can.Bus(interface="virtual", channel=self.channel)
        self.free_at = 0.0          # when the bus is idle again [us]
        self.frames = 0
        self.busy_us = 0.0
        self.wires: dict[int, CanWire] = {}
        self._open = True
        # python-can warns at exit about virtual buses nobody shut down.
        atexit.register(self.shutdown)

    def transmit(self, wire: CanWire, now_us: int, data: bytes) -> float:
        """Put ``data`` on the bus as frames of ``wire``'s id; returns when the last frame
        has been received (the scheduler's dispatch by id queues them on the wire)."""
        start = max(float(now_us), self.free_at)
        t = start
        for pos in range(0, len(data), 8):
            chunk = data[pos:pos + 8]
            self.tx.send(can.Message(arbitration_id=wire.can_id, data=chunk,
                                     is_extended_id=True))
            frame = self.rx.recv(0)
            if frame is None:  # pragma: no cover - the virtual bus is synchronous
                raise RuntimeError(f"CAN frame of {wire.name} was not delivered")
            t += frame_bits(len(chunk)) * self.bit_us
            self.frames += 1
            self.wires[frame.arbitration_id].deliver(bytes(frame.data))
        self.busy_us += t - start
        self.free_at = t
        return t

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self.tx.shutdown()
            self.rx.shutdown()


class CanWire(Wire):
    """One direction between two neighbours, carried over the shared :class:`CanBus`.

    Same interface as :class:`~robomat.sim.links.Wire` (``send``, ``take``, ``clear``,
    counters, fault injection on the byte stream), so the chain scheduler is unchanged.
    """

    def __init__(self, name: str, bus: CanBus, latency_us: int, seed: int,
                 faults: LinkFaults | None = None) -> None:
        super().__init__(name, bus.bitrate // 10, latency_us, seed, faults)
        self.bus = bus
        self.can_id = can_id(name)
        self._received = bytearray()
        bus.wires[self.can_id] = self

    def deliver(self, data: bytes) -> None:
        self._received += data

    def send(self, now_us: int, data: bytes) -> int | None:
        self.bytes += len(data)
        self.chunks += 1
        delay = 0
        if self.faults is not None:
            data, delay = self._faulty(data)
        if not data:
            return None
        done = self.bus.transmit(self, now_us, data)
        received = bytes(self._received)
        self._received.clear()
        self.free_at = done
        arrival = max(int(done + 0.999999) + self.latency_us + delay, self.last_arrival)
        self.last_arrival = arrival
        self.queue.append((arrival, received))
        return arrival


def install(chain: Any, bitrate: int = DEFAULT_BITRATE, latency_us: int = 0) -> CanBus:
    """Put every wire of a freshly made :class:`~robomat.sim.chain.Chain` on one CAN bus
    (same names, same fault settings); call it before any traffic (before the chain
    first runs: a chain already running on the C engine's UART wires keeps them)."""
    if getattr(chain, "_sim", None) is not None:
        raise InputError("install the CAN bus before the chain runs (it already runs on "
                         "the UART wires of the C engine)")
    bus = CanBus(bitrate)
    chain._wires[:] = [CanWire(w.name, bus, latency_us, chain.seed, w.faults)
                       for w in chain._wires]
    return bus
