"""The UART wire model of the simulated chain, with seeded fault injection.

A :class:`Wire` is one direction of one UART: a byte stream at ``baud`` (8N1: 10 bits a
byte) with a fixed ``latency_us``. Bytes written at time t start on the wire when the
previous ones are out, ``max(t, free_at)``, take ``byte_us`` each, and the chunk arrives
``latency_us`` after its last stop bit. A chunk is one frame of what the sender wrote
(the firmware writes whole frames: ``uart_write`` is all or nothing; the chain cuts what a
node wrote in one go at frame boundaries), and the receiver gets a chunk at the arrival
time of its last byte: the link layer cannot act on a frame before its sync byte anyway,
so delivering per frame instead of per byte changes no decision. (Per write it would: an
IK_GOAL forwarded together with the IK_PREFIX behind it would reach the next node only
with the prefix's last byte.)
Everything is integer microseconds; order is always kept (a UART cannot reorder).

Faults (:class:`LinkFaults`, all probabilities, default 0) act per frame (the chunk is
split at frame boundaries: ``len`` byte first, as ``rm_link`` writes them) or per byte,
drawn from the wire's own ``random.Random`` seeded from the chain's seed and the wire's
name, so the same seed gives the same faults, byte for byte. ``Wire.injected`` counts
what was done.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass, fields

__all__ = ["LinkFaults", "Wire", "byte_time_us"]


def byte_time_us(baud: int) -> float:
    """Time of one 8N1 character (start + 8 data + stop = 10 bits) in microseconds."""
    if baud <= 0:
        raise ValueError(f"baud must be > 0, got {baud}")
    return 10e6 / baud


@dataclass(frozen=True)
class LinkFaults:
    """Fault rates of a wire (probabilities in [0, 1]).

    corrupt: a frame gets one random bit flipped. drop: a frame is lost. duplicate: a
    frame is sent twice. delay: a frame (and, to keep order, everything after it) is held
    back by ``delay_us``. byte_corrupt / byte_drop: the same per byte.
    """

    corrupt: float = 0.0
    drop: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_us: int = 2000
    byte_corrupt: float = 0.0
    byte_drop: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "delay_us":
                if not isinstance(v, int) or v < 0:
                    raise ValueError(f"delay_us must be an integer >= 0, got {v!r}")
            elif not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"fault rate {f.name} must be in [0, 1], got {v!r}")

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self) if f.name != "delay_us")


def split_frames(data: bytes) -> list[bytes]:
    """Cut what a node wrote into frames by their length byte (a malformed tail stays one
    piece)."""
    out = []
    pos = 0
    while pos < len(data):
        length = data[pos]
        if length < 5 or pos + length > len(data):
            out.append(data[pos:])
            break
        out.append(data[pos:pos + length])
        pos += length
    return out


class Wire:
    """One direction of a UART between two ports (see the module docstring)."""

    def __init__(self, name: str, baud: int, latency_us: int, seed: int,
                 faults: LinkFaults | None = None) -> None:
        if latency_us < 0:
            raise ValueError(f"latency_us must be >= 0, got {latency_us}")
        self.name = name
        self.byte_us = byte_time_us(baud)
        self.latency_us = int(latency_us)
        self.faults = faults if faults is not None and faults.active else None
        self.rng = random.Random(f"{seed}:{name}")
        self.free_at = 0.0          # when the last queued stop bit leaves [us, float]
        self.last_arrival = 0       # arrivals never go back in time (order is kept)
        self.queue: deque[tuple[int, bytes]] = deque()
        self.bytes = 0              # bytes written by the sender (before faults)
        self.chunks = 0
        self.injected = {"corrupt": 0, "drop": 0, "duplicate": 0, "delay": 0,
                         "byte_corrupt": 0, "byte_drop": 0}

    def _faulty(self, data: bytes) -> tuple[bytes, int]:
        f = self.faults
        assert f is not None
        rng = self.rng
        out = bytearray()
        delay = 0
        for frame in split_frames(data):
            if f.drop and rng.random() < f.drop:
                self.injected["drop"] += 1
                continue
            fr = bytearray(frame)
            if f.corrupt and rng.random() < f.corrupt:
                k = rng.randrange(len(fr))
                fr[k] ^= 1 << rng.randrange(8)
                self.injected["corrupt"] += 1
            if f.byte_corrupt or f.byte_drop:
                kept = bytearray()
                for b in fr:
                    if f.byte_drop and rng.random() < f.byte_drop:
                        self.injected["byte_drop"] += 1
                        continue
                    if f.byte_corrupt and rng.random() < f.byte_corrupt:
                        b ^= 1 << rng.randrange(8)
                        self.injected["byte_corrupt"] += 1
                    kept.append(b)
                fr = kept
            if f.delay and rng.random() < f.delay:
                delay = max(delay, f.delay_us)
                self.injected["delay"] += 1
            out += fr
            if f.duplicate and rng.random() < f.duplicate:
                self.injected["duplicate"] += 1
                out += fr
        return bytes(out), delay

    def send(self, now_us: int, data: bytes) -> int | None:
        """Put bytes on the wire at ``now_us``; returns their arrival time (None if the
        faults ate all of them)."""
        self.bytes += len(data)
        self.chunks += 1
        delay = 0
        if self.faults is not None:
            data, delay = self._faulty(data)
        # the sender's UART still spends the time of what it wrote (drops happen on the wire)
        start = max(float(now_us), self.free_at)
        self.free_at = start + self.byte_us * len(data)
        if not data:
            return None
        arrival = max(int(self.free_at + 0.999999) + self.latency_us + delay, self.last_arrival)
        self.last_arrival = arrival
        self.queue.append((arrival, data))
        return arrival

    def take(self, now_us: int) -> bytes:
        """All bytes that have arrived by ``now_us``, oldest first."""
        q = self.queue
        if not q or q[0][0] > now_us:
            return b""
        parts = []
        while q and q[0][0] <= now_us:
            parts.append(q.popleft()[1])
        return b"".join(parts)

    def clear(self) -> None:
        """Forget bytes in flight (the receiver restarted: its UART lost them)."""
        self.queue.clear()
