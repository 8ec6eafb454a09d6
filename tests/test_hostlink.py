"""The host's link (robomat.firmware.hostlink.HostLink: rm_link.c through cffi) against the
Python link it replaced, which stays as the test oracle: delivery through a lossy wire, the
parser's counts and the line's noise, counters past the C struct's 16 bits, send errors, the
flood guard, the 32-bit clock; and no production module uses the Python link any more."""

from __future__ import annotations

import ast
import random
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_link_reliable import SETTINGS, PyEnd, run_pair
from test_protocol import _mixed_streams as mixed_streams

from robomat import facts
from robomat import protocol as P
from robomat.errors import InputError, LinkError
from robomat.firmware import HostLink

ROOT = Path(__file__).resolve().parents[1]
RM_ERR_FULL = int(facts.Err.FULL)


class Wire:
    """A pyserial-like stream: ``incoming`` to read, and what the link wrote."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.written = bytearray()
        self.incoming = incoming

    @property
    def in_waiting(self) -> int:
        return len(self.incoming)

    def read(self, size: int = 1) -> bytes:
        out, self.incoming = self.incoming[:size], self.incoming[size:]
        return out

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def frames(self) -> list[P.Frame]:
        out = [P.Frame.from_raw(r) for r in P.FrameParser().feed(bytes(self.written))]
        self.written.clear()
        return out


class HostEnd(PyEnd):
    """HostLink with test_link_reliable's end interface (one wire chunk per frame): the
    Python end's methods, since HostLink offers the Python link's surface."""

    def __init__(self) -> None:
        self.wire = Wire()
        self.link = HostLink(self.wire, clock_us=lambda: 0)

    def take(self) -> list[bytes]:
        data = bytes(self.wire.written)
        self.wire.written.clear()
        return P.FrameParser().feed(data) if data else []


@pytest.mark.parametrize("seed", [4, 5])
def test_host_link_and_the_python_oracle_deliver_exactly_once_in_order(seed: int) -> None:
    a, b = HostEnd(), PyEnd()
    sa, gb, sb, ga = run_pair(a, b, 120, random.Random(seed), drop=0.1, flip=0.1)
    assert gb == sa and ga == sb and len(sa) == 120
    assert a.stats["tx_frames"] == 120 and a.stats["rx_frames"] > 120
    assert a.stats["retransmits"] > 0 and a.stats["crc_errors"] + a.stats["naks_received"] > 0
    assert a.stats["tx_short"] == 0  # the host's uart_write takes every byte


def test_lossless_exchange_matches_the_oracle_counter_for_counter() -> None:
    a, b = HostEnd(), PyEnd()
    sa, gb, sb, ga = run_pair(a, b, 60, random.Random(1), latency_us=2000)
    assert gb == sa and ga == sb
    assert {k: a.stats[k] for k in P.LINK_COUNTERS} == b.stats
    assert a.rto_us == b.rto_us == 25_000  # RTT 4 ms: the RTO's floor


@SETTINGS
@given(mixed_streams(), st.integers(1, 70))
def test_noise_is_every_byte_outside_a_good_frame(data: bytes, chunk: int) -> None:
    link = HostLink(Wire(), clock_us=lambda: 0)
    for i in range(0, len(data), chunk):  # chunking must not matter
        link.feed(data[i:i + chunk])
    oracle = P.FrameParser()
    frames = oracle.feed(data)
    assert link.rx_bytes == len(data)
    pending = len(oracle._buf)  # the frame still arriving is not noise (yet)
    assert link.noise_bytes == len(data) - sum(len(f) for f in frames) - pending
    # the Python parser leaves idle fill and the sync that ends a hunt out of its noise
    assert oracle.noise_bytes <= link.noise_bytes
    assert link.noise_bytes - oracle.noise_bytes <= data.count(P.SYNC)
    st_ = link.stats
    for name in ("crc_errors", "length_errors", "sync_errors"):
        assert st_[name] == oracle.stats[name]
    assert st_["rx_frames"] + st_["header_errors"] == oracle.stats["frames"] == len(frames)


def test_counters_count_on_past_the_c_structs_16_bits() -> None:
    link = HostLink(Wire(), clock_us=lambda: 0)
    link.feed(b"\x00\x7e" * 70_000)  # a bad length byte and the sync that ends its hunt
    assert link.stats["length_errors"] == 70_000
    assert link.c_link.stats.length_errors == 70_000 - 65_536  # where uint16_t wrapped
    assert link.noise_bytes == link.rx_bytes == 140_000


def test_send_refuses_a_bad_length_and_a_full_window() -> None:
    wire = Wire()
    link = HostLink(wire, clock_us=lambda: 0)
    for bad in (b"", bytes(P.PAYLOAD_MAX + 1), bytes(70_000)):
        with pytest.raises(InputError, match=f"payload of {len(bad)} bytes outside 1..59"):
            link.send(bad)
    assert not link.can_send(70_000) and not link.can_send(P.TX_BYTES + 1)
    for k in range(P.WINDOW):
        assert link.can_send(1)
        link.send(bytes([k + 1]))
    assert not link.can_send(1) and link.in_flight == P.WINDOW
    with pytest.raises(LinkError, match="link window full"):
        link.send(b"\x05")
    assert link.stats["tx_frames"] == P.WINDOW
    # no peer acked the SYN: the payloads wait behind it
    assert [(f.kind, f.seq) for f in wire.frames()] == [(P.SYN, 0)]


def test_poll_drops_a_flood_backlog_but_the_newest_bytes() -> None:
    frame = bytes([P.SYNC]) + P.encode_frame(b"", 7, P.SYN)
    flood = bytes([0x00]) * (P.RX_BACKLOG_MAX + 1 - len(frame)) + frame
    wire = Wire(flood)
    link = HostLink(wire, clock_us=lambda: 0)
    link.poll()
    assert link.rx_dropped_bytes == P.RX_BACKLOG_MAX + 1 - P.RX_BACKLOG_KEEP
    assert link.rx_bytes == P.RX_BACKLOG_KEEP
    # the kept zeros are one bad length and its hunt for the sync; the SYN behind them counts
    assert link.stats["rx_frames"] == 1 and link.stats["length_errors"] == 1
    assert link.noise_bytes == P.RX_BACKLOG_KEEP - (len(frame) - 1)
    assert [(f.kind, f.seq) for f in wire.frames()] == [(P.ACK, 7), (P.SYN, 0)]


def test_the_retransmission_timer_runs_across_the_32_bit_clock_wrap() -> None:
    t0 = (1 << 32) - 40_000  # the RTO (100 ms) ends past 2^32 us
    wire = Wire()
    link = HostLink(wire, clock_us=lambda: 0)
    link.poll(t0)  # opens with SYN
    assert [f.kind for f in wire.frames()] == [P.SYN]
    link.poll(t0 + P.RTO_INIT_US - 1)
    assert link.stats["timeouts"] == 0 and wire.frames() == []
    link.poll(t0 + P.RTO_INIT_US)  # a wall clock past 2^32: handed to C modulo 2^32
    assert link.stats["timeouts"] == 1 and link.rto_us == 2 * P.RTO_INIT_US
    assert [f.kind for f in wire.frames()] == [P.SYN]


def test_handshake_state_and_deadline_read_the_c_link() -> None:
    """What the simulator's C engine reads to know when the host must next run."""
    clock = [(1 << 32) + 5_000]  # a simulated clock past 2^32 us (a long run)
    wire = Wire()
    link = HostLink(wire, clock_us=lambda: clock[0])
    assert not link.synced and not link.syn_sent and link.deadline_us is None
    link.poll()  # opens with SYN and arms the timer
    assert link.syn_sent and not link.synced
    assert link.deadline_us == clock[0] + P.RTO_INIT_US  # on the clock's own scale
    syn = wire.frames()[0]
    link.feed(P.encode_frame(b"", syn.seq, P.ACK))  # the peer acks the SYN
    assert link.synced and link.deadline_us is None  # nothing unacked: no timer
    clock[0] += 1_000
    link.send(b"\x01")
    assert link.deadline_us is not None and 0 < link.deadline_us - clock[0] <= P.RTO_INIT_US


def test_poll_due_follows_what_rm_link_poll_acts_on() -> None:
    """What a simulator reads to skip the host's polls that would do nothing."""
    clock = [(1 << 32) + 7_000]  # past the C link's 32-bit clock
    stream = Wire()
    link = HostLink(stream, clock_us=lambda: clock[0])
    assert link.poll_due_us() == clock[0] and link.needs_poll()   # not opened yet: SYN due
    link.poll()
    syn_at = clock[0]
    assert link.poll_due_us() == syn_at + P.RTO_INIT_US            # the SYN's timer
    clock[0] += P.RTO_INIT_US - 1
    assert not link.needs_poll()
    clock[0] += 1
    assert link.needs_poll()                                       # the SYN times out
    link.poll()
    assert link.stats["timeouts"] == 1 and not link.needs_poll()
    syn = stream.frames()[-1]
    stream.incoming = P.encode_frame(b"", syn.seq, P.ACK)
    assert link.needs_poll()                                       # bytes wait
    link.poll()
    assert link.synced and link.poll_due_us() is None              # nothing armed
    link.send(b"\x01")
    assert link.poll_due_us() == clock[0] + link.rto_us and not link.needs_poll()


# ------------------------------------------------------------------ production's link


def python_link_uses(source: str) -> list[str]:
    """Where ``source`` names the Python link: ``protocol.Link`` through any alias, a
    ``from ... import Link``, or an import of the module ``protocol.link``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and node.attr == "Link":
            found.append(f"line {node.lineno}: .Link")
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if module == "link" or module.endswith("protocol.link"):
                found.append(f"line {node.lineno}: from {module} import")
            elif any(a.name in ("Link", "link") for a in node.names) and (
                    module.endswith("protocol") or module == ""):
                found.append(f"line {node.lineno}: import Link")
        elif isinstance(node, ast.Import):
            found += [f"line {node.lineno}: import {a.name}" for a in node.names
                      if a.name.endswith("protocol.link")]
    return found


def test_the_scan_finds_each_way_of_naming_the_python_link() -> None:
    assert python_link_uses("from .. import protocol as proto\nx = proto.Link(s)\n")
    assert python_link_uses("from ..protocol import Link\n")
    assert python_link_uses("from ..protocol.link import RTO_MIN_US\n")
    assert python_link_uses("import robomat.protocol.link\n")
    assert not python_link_uses("from ..protocol import RX_BACKLOG_MAX\nx = CLink()\n")


def test_no_production_module_uses_the_python_link() -> None:
    package = ROOT / "host" / "robomat"
    users = {}
    for path in sorted(package.rglob("*.py")):
        if path.is_relative_to(package / "protocol"):
            continue  # its home (and the package's re-export for the tests)
        found = python_link_uses(path.read_text())
        if found:
            users[str(path.relative_to(ROOT))] = found
    assert users == {}, "production runs rm_link.c (firmware.hostlink); protocol.Link is " \
                        f"the tests' oracle: {users}"
