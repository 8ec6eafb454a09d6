"""The host reader survives floods (issue 10, requirement 4): after a burst of garbage, or
a host writing faster than the line carries, Beam resynchronises and answers again, and
what was dropped is counted and shown by the console's `status`.

No wall-clock assertions: the parser's work is counted in bytes examined (linear in the
flood), the pty bridge's intake in bytes per simulated second (the line rate)."""

from __future__ import annotations

import os
import random

from robomat import protocol as P
from robomat.console import Console
from robomat.hardware.beam import Beam
from robomat.sim import Chain
from robomat.sim.chain import HOST_TX_FIFO_BYTES
from robomat.sim.ptybridge import PtyBridge, StreamEndpoint

FLOOD_BYTES = 278_000  # the flood


def garbage(n: int, seed: int = 1) -> bytes:
    rng = random.Random(seed)
    return bytes(rng.randrange(256) for _ in range(n))


def test_the_parser_skips_a_flood_in_linear_work_and_finds_the_frame_behind_it() -> None:
    frame = P.encode_frame(b"\x01\x02\x03", 3)
    parser = P.FrameParser()
    frames = parser.feed(garbage(FLOOD_BYTES) + bytes([P.SYNC]) + frame)
    assert frames == [frame]
    assert parser.noise_bytes >= 0.99 * FLOOD_BYTES
    # every byte once, plus the re-scans of failed frames (at most 63 bytes each)
    assert parser.scanned_bytes <= 1.2 * FLOOD_BYTES


class _Flooding:
    """A port whose line delivers ``flood`` garbage bytes once, then the real bytes."""

    def __init__(self, port, flood: bytes) -> None:
        self.port, self.flood, self.timeout = port, flood, 0
        self.name = "flooded"

    @property
    def in_waiting(self) -> int:
        return len(self.flood) + self.port.in_waiting

    def read(self, size: int = 1) -> bytes:
        if self.flood:
            out, self.flood = self.flood[:size], self.flood[size:]
            return out
        return self.port.read(size)

    def write(self, data: bytes) -> int:
        return self.port.write(data)

    def close(self) -> None:
        self.port.close()


def served(n: int) -> tuple[Chain, PtyBridge]:
    chain = Chain(n, host="raw")
    bridge = PtyBridge(StreamEndpoint(chain.host_stream, chain.run), speed=1.0)
    bridge.start()
    return chain, bridge


def test_a_flood_toward_the_host_is_dropped_unread_and_status_shows_it() -> None:
    import serial

    chain, bridge = served(3)
    try:
        raw = serial.serial_for_url(bridge.port, timeout=0)
        beam = Beam(_Flooding(raw, garbage(FLOOD_BYTES)), timeout_s=10.0)
        assert beam.enumerate(timeout_s=20.0) == 3
        line = beam.line_stats()
        assert line["flood_bytes_dropped"] >= FLOOD_BYTES - P.RX_BACKLOG_KEEP
        assert beam.link.parser.scanned_bytes < 2 * P.RX_BACKLOG_MAX  # not the flood
        result = Console(beam, live=False).execute("status")
        assert result.ok, result.error
        assert result.data["line"]["flood_bytes_dropped"] == line["flood_bytes_dropped"]
        assert "dropped unread in floods" in result.text
        beam.close()
    finally:
        bridge.stop()


def test_a_host_writing_faster_than_the_line_is_held_back_to_the_line_rate() -> None:
    chain, bridge = served(2)
    try:
        fd = os.open(bridge.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        written = 0
        flood = garbage(FLOOD_BYTES)
        try:
            while written < len(flood):
                written += os.write(fd, flood[written:written + 4096])
        except BlockingIOError:
            pass  # the pty is full: the line holds the writer back, as a real port does
        finally:
            os.close(fd)
        assert written < len(flood) // 4  # the pty refused most of it
        # What the bridge took is what the line carried since, plus the adapter's FIFO
        # and one read: never seconds of bytes queued ahead of the host's next request.
        byte_s = 10 / 115200
        carried = bridge.sim_time_s / byte_s
        assert bridge.bytes_in <= carried + HOST_TX_FIFO_BYTES + 4096
    finally:
        bridge.stop()
