"""The host reader survives floods (issue 10, requirement 4): after a burst of garbage, or
a host writing faster than the line carries, Beam resynchronises and answers again, and
what was dropped is counted and shown by the console's `status`.

No wall-clock assertions: the Python parser's work is counted in bytes examined (linear in
the flood), the host link's in bytes handed to rm_link_rx, the pty bridge's intake in bytes
per simulated second (the line rate)."""

from __future__ import annotations

import os
import random

from robomat import protocol as P
from robomat.console import Console
from robomat.firmware.hostlink import HostLink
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


class _Silent:
    def __init__(self) -> None:
        self.written = bytearray()

    def read(self, size: int = 1) -> bytes:
        return b""

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)


def test_the_host_link_finds_the_frame_behind_a_flood_and_counts_the_flood_as_noise() -> None:
    # fed directly (poll's guard would drop most of it): the C parser resynchronises
    link = HostLink(_Silent(), clock_us=lambda: 0)
    syn = P.encode_frame(b"", 5, P.SYN)
    data = P.encode_frame(b"\x01\x02\x03", 5)
    flood = garbage(FLOOD_BYTES)
    link.feed(flood + bytes([P.SYNC]) + syn + data)
    assert link.recv() == b"\x01\x02\x03" and link.recv() is None
    assert link.rx_bytes == FLOOD_BYTES + 1 + len(syn) + len(data)
    # the flood and the sync after it are noise, but for the few garbage runs that happen
    # to pass length, sync and CRC
    assert FLOOD_BYTES - 64 * 4 <= link.noise_bytes <= FLOOD_BYTES + 1
    st = link.stats
    assert st["length_errors"] + st["sync_errors"] + st["crc_errors"] >= FLOOD_BYTES // 400
    assert st["rx_frames"] >= 2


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
        # the link parsed the newest RX_BACKLOG_KEEP bytes of the flood and the replies,
        # never the flood itself
        assert beam.link.rx_bytes < 2 * P.RX_BACKLOG_MAX
        # the kept flood tail is noise, and so is at most the reply its last bytes swallowed
        assert P.RX_BACKLOG_KEEP - P.FRAME_MAX <= line["noise_bytes"]
        assert line["noise_bytes"] <= P.RX_BACKLOG_KEEP + P.FRAME_MAX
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
