"""The reliable link: the C link (rm_link.c through cffi) and the Python link (the host's twin)
against each other and themselves: ordering, loss, handshake, windows, RTT, restarts."""

from __future__ import annotations

import json
import os
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_protocol import _mixed_streams as mixed_streams

from robomat import facts
from robomat import protocol as P
from robomat.errors import LinkError
from robomat.firmware import codec as C

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "shared" / "vectors" / "frames.json").read_text())
RM_ERR_FULL = int(facts.Err.FULL)
# PROTOCOL_EXAMPLES=5000 for a long local run; CI keeps the suite fast.
SETTINGS = settings(max_examples=int(os.environ.get("PROTOCOL_EXAMPLES", "150")), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------ the reliable link

class PyEnd:
    """Python Link with the CLink test interface."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        outer = self

        class Stream:
            def write(self, data: bytes) -> int:
                outer.chunks.append(bytes(data))
                return len(data)

            def read(self, size: int = 1) -> bytes:
                return b""

        self.link = P.Link(Stream(), clock_us=lambda: 0)

    def send(self, payload: bytes, now: int) -> int:
        try:
            self.link.send(payload, now)
        except LinkError:
            return RM_ERR_FULL
        return 0

    def feed(self, data: bytes, now: int) -> list[bytes]:
        self.link.feed(data, now)
        out = []
        while (p := self.link.recv()) is not None:
            out.append(p)
        return out

    def poll(self, now: int) -> None:
        self.link.poll(now)

    def take(self) -> list[bytes]:
        out, self.chunks = self.chunks, []
        return out

    @property
    def stats(self) -> dict[str, int]:
        return self.link.stats

    @property
    def rto_us(self) -> int:
        return self.link.rto_us

    @property
    def in_flight(self) -> int:
        return self.link.in_flight


class CEnd:
    def __init__(self) -> None:
        self.link = C.CLink()
        self.chunks: list[bytes] = []

    def send(self, payload: bytes, now: int) -> int:
        return self.link.send(payload, now)

    def feed(self, data: bytes, now: int) -> list[bytes]:
        return self.link.feed(data, now)

    def poll(self, now: int) -> None:
        self.link.poll(now)

    def take(self) -> list[bytes]:
        # the C link writes whole frames; split its byte output back into frames
        data = self.link.take_output()
        return P.FrameParser().feed(data) if data else []

    @property
    def stats(self) -> dict[str, int]:
        return self.link.stats

    @property
    def rto_us(self) -> int:
        return self.link.rto_us

    @property
    def in_flight(self) -> int:
        return self.link.in_flight


Ends = Callable[[], Any]


def run_pair(a: Any, b: Any, n_msgs: int, rng: random.Random, *, drop: float = 0.0,
             flip: float = 0.0, latency_us: int = 3000, step_us: int = 1000,
             max_steps: int = 200_000, restart: Callable[[int], None] | None = None
             ) -> tuple[list[bytes], list[bytes], list[bytes], list[bytes]]:
    """Both ends send n_msgs payloads to each other through a lossy wire with a delay."""
    sent: dict[int, list[bytes]] = {0: [], 1: []}
    got: dict[int, list[bytes]] = {0: [], 1: []}
    ends = [a, b]
    wire: list[list[tuple[int, bytes]]] = [[], []]
    t = 0
    for step in range(max_steps):
        if restart is not None:
            restart(step)
        quiet = True
        for i, end in enumerate(ends):
            if len(sent[i]) < n_msgs:
                payload = bytes([i, len(sent[i]) & 0xFF]) + rng.randbytes(rng.randint(0, 50))
                if end.send(payload, t) == 0:
                    sent[i].append(payload)
            end.poll(t)
            for chunk in end.take():
                quiet = False
                if rng.random() < drop:
                    continue
                if rng.random() < flip:
                    k = rng.randrange(len(chunk))
                    chunk = chunk[:k] + bytes([chunk[k] ^ (1 << rng.randrange(8))]) + chunk[k + 1:]
                wire[i].append((t + latency_us, chunk))
        for i in range(2):
            due = [c for when, c in wire[i] if when <= t]
            wire[i] = [(w, c) for w, c in wire[i] if w > t]
            for chunk in due:
                got[1 - i] += ends[1 - i].feed(chunk, t)
        t = (t + step_us) & 0xFFFFFFFF
        if (all(len(got[i]) >= n_msgs for i in range(2)) and not wire[0] and not wire[1]
                and quiet and a.in_flight == b.in_flight == 0):
            break
    return sent[0], got[1], sent[1], got[0]


PAIRS = {"c-c": (CEnd, CEnd), "py-py": (PyEnd, PyEnd), "c-py": (CEnd, PyEnd)}


@pytest.mark.parametrize("kinds", PAIRS.values(), ids=PAIRS.keys())
def test_lossless_link_delivers_in_order_without_retransmits(kinds: tuple[Ends, Ends]) -> None:
    a, b = kinds[0](), kinds[1]()
    sa, gb, sb, ga = run_pair(a, b, 60, random.Random(1), latency_us=2000)
    assert gb == sa and ga == sb and len(sa) == 60
    for end in (a, b):
        assert end.stats["retransmits"] == 0 and end.stats["timeouts"] == 0
        assert end.stats["crc_errors"] == end.stats["duplicates"] == 0
        assert end.stats["tx_frames"] == 60
    # RTT is 4 ms (2 ms each way, +1 ms of polling): RTO sits at the 25 ms floor
    assert a.rto_us == 25_000


@pytest.mark.parametrize("kinds", PAIRS.values(), ids=PAIRS.keys())
@pytest.mark.parametrize("seed", [2, 3])
def test_lossy_link_delivers_exactly_once_in_order(kinds: tuple[Ends, Ends], seed: int) -> None:
    a, b = kinds[0](), kinds[1]()
    sa, gb, sb, ga = run_pair(a, b, 120, random.Random(seed), drop=0.1, flip=0.1)
    assert gb == sa and ga == sb and len(sa) == 120
    total = {k: a.stats[k] + b.stats[k] for k in a.stats if k in b.stats}
    assert total["retransmits"] > 0 and total["crc_errors"] > 0 and total["naks_sent"] > 0
    assert total["duplicates"] > 0 and total["timeouts"] > 0


@pytest.mark.parametrize("kind", [CEnd, PyEnd], ids=["c", "py"])
def test_window_is_also_bounded_by_the_retransmit_ring(kind: Ends) -> None:
    end = kind()
    end.poll(0)
    end.feed(_ack(0), 0)
    assert end.send(bytes(59), 1) == 0 and end.send(bytes(59), 2) == 0
    assert end.send(bytes(11), 3) == RM_ERR_FULL  # 129 > 128 ring bytes
    assert end.send(bytes(10), 4) == 0            # 128 fits, and wraps the ring
    assert end.send(b"x", 5) == RM_ERR_FULL
    end.feed(_ack(1), 6)                          # frees 59 bytes
    assert end.send(bytes(range(59)), 7) == 0     # stored across the ring's end
    end.take()
    end.feed(_ack(2, P.NAK), 8)                   # resend 2, 3 from the ring
    frames = [P.Frame.from_raw(f) for f in end.take()] if kind is PyEnd else \
        _frames_of(b"".join(end.take()))
    assert frames == [P.Frame(P.DATA, 2, bytes(10)), P.Frame(P.DATA, 3, bytes(range(59)))]


def _ack(seq: int, kind: int = P.ACK) -> bytes:
    return P.encode_frame(b"", seq, kind)


def _frames_of(data: bytes) -> list[P.Frame]:
    return [P.Frame.from_raw(f) for f in P.FrameParser().feed(data)]


def test_handshake_holds_data_until_the_syn_is_acked() -> None:
    link = C.CLink()
    link.poll(0)
    assert _frames_of(link.take_output()) == [P.Frame(P.SYN, 0, b"")]
    assert link.send(b"early", 10) == 0
    assert link.take_output() == b""  # queued, not sent
    link.poll(100_000)  # SYN timer (100 ms initial RTO): SYN again, RTO doubled
    assert _frames_of(link.take_output()) == [P.Frame(P.SYN, 0, b"")]
    assert link.rto_us == 200_000
    link.feed(_ack(3), 100_010)  # not the SYN's number: ignored
    assert link.stats["acks_ignored"] == 1 and link.take_output() == b""
    link.feed(_ack(0), 100_020)
    assert _frames_of(link.take_output()) == [P.Frame(P.DATA, 0, b"early")]
    peer = C.CLink()
    assert peer.feed(b"garbage~" + P.encode_frame(b"x", 9), 0) == []
    # no SYN seen yet: no NAK for the garbage (no numbering to NAK with), SYNREQ for DATA
    assert peer.take_output() == P.encode_frame(b"", 0, P.SYNREQ)
    assert peer.stats["syn_requests"] == 1 and peer.stats["naks_sent"] == 0
    peer.feed(P.encode_frame(b"", 9, P.SYN), 0)  # a SYN sets what the receiver expects
    assert peer.take_output() == _ack(9) and peer.stats["resyncs"] == 1
    assert peer.feed(P.encode_frame(b"x", 9), 1) == [b"x"]
    assert link.send(b"late", 100_030) == 0
    assert _frames_of(link.take_output()) == [P.Frame(P.DATA, 1, b"late")]
    link.feed(P.encode_frame(b"", 0, P.SYNREQ), 100_040)  # the peer restarted: reopen
    assert _frames_of(link.take_output()) == [P.Frame(P.SYN, 0, b"")]  # 0 still unacked
    assert link.stats["rehandshakes"] == 1
    link.feed(_ack(0, P.NAK), 100_050)  # a NAK does not open the link
    assert link.take_output() == b"" and link.stats["acks_ignored"] == 2
    link.feed(_ack(0), 100_060)  # reopened: the unacked frames again
    assert _frames_of(link.take_output()) == [P.Frame(P.DATA, 0, b"early"),
                                             P.Frame(P.DATA, 1, b"late")]


def _synced(link: C.CLink) -> C.CLink:
    link.poll(0)
    link.feed(_ack(0), 0)
    link.take_output()
    return link


def test_window_full_and_timeout_backoff() -> None:
    link = _synced(C.CLink())
    for i in range(4):
        assert link.send(bytes([i]), 0) == 0
    assert link.send(b"x", 0) == RM_ERR_FULL
    assert link.in_flight == 4
    assert link.send(b"", 0) == -1 and link.send(bytes(60), 0) == -1  # RM_ERR_INVAL
    assert _frames_of(link.take_output()) == [P.Frame(P.DATA, i, bytes([i])) for i in range(4)]
    t, rtos = 0, []
    for _ in range(8):  # no answer: RTO doubles from 100 ms up to the 1 s ceiling
        t += link.rto_us
        link.poll(t - 1)
        assert link.take_output() == b""
        link.poll(t)
        assert len(_frames_of(link.take_output())) == 4
        rtos.append(link.rto_us)
    assert rtos == [200_000, 400_000, 800_000, 1_000_000, 1_000_000, 1_000_000, 1_000_000,
                    1_000_000]
    assert link.stats["timeouts"] == 8 and link.stats["retransmits"] == 32


@pytest.mark.parametrize("delay_us", [10_000, 300_000, 2_000_000])
def test_rtt_estimate_follows_rfc6298(delay_us: int) -> None:
    link = _synced(C.CLink())
    t = 0
    for i in range(40):
        assert link.send(b"m", t) == 0
        t = (t + delay_us) & 0xFFFFFFFF
        link.feed(_ack((i + 1) % 16), t)
        t += 10
    expected = min(max(min(delay_us, 1_000_000) + 1000, 25_000), 1_000_000)
    assert abs(link.rto_us - expected) <= expected // 50
    assert link.stats["timeouts"] == 0 or delay_us > 1_000_000


def test_receiver_acks_duplicates_and_naks_a_gap_once() -> None:
    link = C.CLink()
    f0, f1, f2, f3 = (P.encode_frame(bytes([i + 1]), i, P.DATA) for i in range(4))
    link.feed(P.encode_frame(b"", 0, P.SYN), 0)
    assert link.take_output() == _ack(0)
    assert link.feed(f0, 0) == [b"\x01"]
    assert link.take_output() == _ack(1)
    assert link.feed(f0, 1) == []  # retransmit: dropped, acked again
    assert link.take_output() == _ack(1) and link.stats["duplicates"] == 1
    assert link.feed(f2 + f3, 2) == []  # f1 lost: one NAK for the gap
    assert link.take_output() == _ack(1, P.NAK)
    assert link.stats["out_of_order"] == 2 and link.stats["naks_sent"] == 1
    assert link.feed(f1 + f2 + f3, 3) == [b"\x02", b"\x03", b"\x04"]
    assert link.take_output() == _ack(2) + _ack(3) + _ack(4)
    garbled = f0[:3] + bytes([f0[3] ^ 0x40]) + f0[4:]
    assert link.feed(garbled, 4) == []
    assert link.take_output() == _ack(4, P.NAK) and link.stats["crc_errors"] == 1


def test_nak_triggers_immediate_go_back_n() -> None:
    link = _synced(C.CLink())
    for i in range(3):
        link.send(bytes([i + 1]), 0)
    link.take_output()
    link.feed(_ack(1, P.NAK), 5)  # frame 0 acked, resend 1 and 2 now
    resent = _frames_of(link.take_output())
    assert resent == [P.Frame(P.DATA, 1, b"\x02"), P.Frame(P.DATA, 2, b"\x03")]
    assert link.in_flight == 2 and link.stats["naks_received"] == 1
    link.feed(_ack(9), 6)  # acks frames never sent: the peer restarted, handshake again
    assert link.in_flight == 2 and link.stats["acks_ignored"] == 1
    assert _frames_of(link.take_output()) == [P.Frame(P.SYN, 1, b"")]
    link.feed(_ack(1), 7)
    assert _frames_of(link.take_output()) == resent


def test_short_uart_writes_are_counted_and_acks_resent() -> None:
    link = C.CLink(writable=2)
    link.feed(P.encode_frame(b"", 4, P.SYN), 0)
    assert link.stats["tx_short"] == 1 and len(link.take_output()) == 2
    link.writable = None
    link.poll(1)  # the ack again, then this end's own SYN
    assert link.take_output() == _ack(4) + P.encode_frame(b"", 0, P.SYN)


@pytest.mark.parametrize("kinds", PAIRS.values(), ids=PAIRS.keys())
@pytest.mark.parametrize("who", ["sender", "receiver"])
@pytest.mark.parametrize("after", [3, 6, 21])
def test_link_recovers_from_a_restart(kinds: tuple[Ends, Ends], who: str, after: int) -> None:
    """One end restarts mid-stream; after it, everything sent arrives exactly once."""
    a, b = kinds[0](), kinds[1]()
    run_pair(a, b, after, random.Random(4))
    if who == "sender":
        a = kinds[0]()
    else:
        b = kinds[1]()
    sa, gb, sb, ga = run_pair(a, b, 30, random.Random(5), drop=0.05)
    assert gb == sa and ga == sb and len(sa) == 30


def test_python_link_over_pyserial_loopback() -> None:
    port = serial.serial_for_url("loop://", timeout=0)
    link = P.Link(port)
    link.send_message("PING", dst=P.BROADCAST, token=1234)
    msg = P.decode_message(link.wait(1.0))
    assert msg == P.Message("PING", {"dst": 0xFFFF, "hops": 0, "token": 1234})
    link.poll()
    # SYN, the ACK of it, DATA, the ACK of that: all its own, looped back
    assert link.in_flight == 0 and link.stats["rx_frames"] == 4


_link_ops = st.lists(st.one_of(
    st.tuples(st.just("feed"), mixed_streams(), st.integers(0, 300_000)),
    st.tuples(st.just("send"), st.binary(min_size=1, max_size=59), st.just(0)),
    st.tuples(st.just("poll"), st.just(b""), st.integers(0, 6_000_000)),
), max_size=25)


@SETTINGS
@given(_link_ops)
def test_c_and_python_links_behave_identically(ops: list[tuple[str, bytes, int]]) -> None:
    """Same bytes in, same sends, same clock: same bytes out, same deliveries, same counters
    (the Python Link is the firmware's link rule for rule)."""
    c, py = CEnd(), PyEnd()
    t = 0xFFFF0000  # the clock wraps
    for op, data, dt in ops:
        t = (t + dt) & 0xFFFFFFFF
        if op == "feed":
            assert c.feed(data, t) == py.feed(data, t)
        elif op == "send":
            assert c.send(data, t) == py.send(data, t)
        else:
            c.poll(t)
            py.poll(t)
        assert c.link.take_output() == b"".join(py.take())
        assert {k: c.stats[k] for k in P.LINK_COUNTERS} == py.stats
        assert c.link.in_flight == py.link.in_flight and c.rto_us == py.rto_us
