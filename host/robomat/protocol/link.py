"""The reliable link, ``firmware/core/rm_link.c`` in Python rule for rule: go-back-N with a
window, cumulative ACK, one NAK per gap, RFC 6298 retransmission timer, SYN handshake."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from .. import facts
from ..errors import InputError, LinkError
from .codec import Message, decode_message, encode_message
from .framing import Frame, FrameParser, encode_frame
from .spec import ACK, DATA, NAK, PAYLOAD_MAX, SEQ_MOD, SPEC, SYN, SYNREQ, TX_BYTES, WINDOW

RTO_MIN_US: int = SPEC["frame"]["rto_us"]["min"]
RTO_MAX_US: int = SPEC["frame"]["rto_us"]["max"]
RTO_INIT_US: int = SPEC["frame"]["rto_us"]["initial"]
RTO_GRANULARITY_US: int = SPEC["frame"]["rto_us"]["granularity"]  # RFC 6298's G

#: A poll that finds more than this waiting (1.4 s of a 115200-baud line: far more than
#: arrives between two polls of a host that keeps up) keeps only the newest RX_BACKLOG_KEEP
#: bytes, so a flood costs the reader one read, not seconds of parsing behind it.
RX_BACKLOG_MAX = 16384
RX_BACKLOG_KEEP = 1024

#: rm_link.c's counters (shared/facts.json) but tx_short: the Python link hands each frame to
#: its stream whole, so a short UART write has no place here.
LINK_COUNTERS: tuple[str, ...] = tuple(n for n in facts.LINK_STAT_FIELDS if n != "tx_short")


class ByteStream(Protocol):
    def write(self, data: bytes) -> int | None: ...
    def read(self, size: int = 1) -> bytes: ...


class Link:
    """The firmware link (``rm_link.c``) in Python, rule for rule, over a byte stream.

    ``stream`` is anything with ``write(bytes)`` and ``read(n)``: a pyserial port (only
    ``in_waiting`` bytes are read, so poll never blocks), ``serial_for_url('loop://')``, or
    an object whose ``read`` returns what is available.
    Times are integer microseconds from ``clock_us`` (default: the monotonic clock).
    Go-back-N, window 4 frames / 128 payload bytes, cumulative ACK, one NAK per gap, RFC 6298
    retransmission timer, SYN handshake before the first DATA (see firmware/core/rm_link.h).
    """

    def __init__(self, stream: ByteStream,
                 clock_us: Callable[[], int] | None = None) -> None:
        self.stream = stream
        self.clock_us = clock_us or (lambda: time.monotonic_ns() // 1000)
        self.parser = FrameParser()
        self.stats: dict[str, int] = dict.fromkeys(LINK_COUNTERS, 0)
        self.rx_dropped_bytes = 0  # flood backlog skipped unread (RX_BACKLOG_MAX)
        self._tx: dict[int, tuple[bytes, int, bool]] = {}  # seq -> (payload, sent_us, retx)
        self.tx_una = 0           # oldest unacked seq
        self.tx_next = 0          # next seq to send
        self.rx_next = 0          # next seq expected
        self.synced = False       # the peer acked our SYN: DATA may flow
        self.syn_sent = False
        self.rx_started = False   # a SYN arrived since start: we know the peer's numbering
        self.nak_sent = False
        self.srtt_us8 = 0         # SRTT * 8
        self.rttvar_us4 = 0       # RTTVAR * 4
        self.have_rtt = False
        self.rto_us = RTO_INIT_US
        self.deadline_us: int | None = None
        self._rx: list[bytes] = []

    # -- sending
    @property
    def in_flight(self) -> int:
        return (self.tx_next - self.tx_una) % SEQ_MOD

    def can_send(self, length: int = 1) -> bool:
        """Whether :meth:`send` takes a ``length``-byte payload now (window and ring)."""
        used = sum(len(p) for p, _, _ in self._tx.values())
        return self.in_flight < WINDOW and used + length <= TX_BYTES

    def send(self, payload: bytes, now_us: int | None = None) -> None:
        """Queue and transmit one payload; LinkError when the window is full."""
        now = self.clock_us() if now_us is None else now_us
        if not 1 <= len(payload) <= PAYLOAD_MAX:
            raise InputError(f"payload of {len(payload)} bytes outside 1..{PAYLOAD_MAX}")
        if not self.can_send(len(payload)):
            raise LinkError(f"link window full ({self.in_flight} of {WINDOW} frames, "
                            f"{len(payload)} more bytes over {TX_BYTES} unacknowledged)")
        seq = self.tx_next
        self._tx[seq] = (bytes(payload), now, False)
        self.tx_next = (seq + 1) % SEQ_MOD
        self.stats["tx_frames"] += 1
        if not self.synced:
            if not self.syn_sent:
                self._send_syn(now)
            return
        self._send_slot(seq, now)
        if self.deadline_us is None:
            self.deadline_us = now + self.rto_us

    def send_message(self, name: str, fields: dict[str, Any] | None = None,
                     **kw: Any) -> None:
        self.send(encode_message(name, fields, **kw))

    def _write(self, data: bytes) -> None:
        self.stream.write(data)

    def _send_slot(self, seq: int, now: int, retx: bool = False) -> None:
        payload, _, was = self._tx[seq]
        self._tx[seq] = (payload, now, was or retx)
        self._write(encode_frame(payload, seq, DATA))

    def _send_syn(self, now: int) -> None:
        self.syn_sent = True
        self._write(encode_frame(b"", self.tx_una, SYN))
        self.deadline_us = now + self.rto_us

    def _retransmit(self, now: int) -> None:
        seq = self.tx_una
        while seq != self.tx_next:
            self._send_slot(seq, now, retx=True)
            self.stats["retransmits"] += 1
            seq = (seq + 1) % SEQ_MOD
        self.deadline_us = now + self.rto_us

    def _rtt_sample(self, rtt_us: int) -> None:
        r = min(max(rtt_us, 0), RTO_MAX_US)
        if not self.have_rtt:
            self.srtt_us8 = r << 3
            self.rttvar_us4 = r << 1
            self.have_rtt = True
        else:
            delta = r - (self.srtt_us8 >> 3)
            self.srtt_us8 += delta
            self.rttvar_us4 += abs(delta) - (self.rttvar_us4 >> 2)
        rto = (self.srtt_us8 >> 3) + max(RTO_GRANULARITY_US, self.rttvar_us4)
        self.rto_us = min(max(rto, RTO_MIN_US), RTO_MAX_US)

    def _on_ack(self, ack: int, now: int, nak: bool) -> None:
        advance = (ack - self.tx_una) % SEQ_MOD
        if not self.synced:
            if nak or not self.syn_sent or advance != 0:
                self.stats["acks_ignored"] += 1
                return
            self.synced, self.syn_sent, self.deadline_us = True, False, None
            seq = self.tx_una
            while seq != self.tx_next:
                self._send_slot(seq, now)
                seq = (seq + 1) % SEQ_MOD
            if self.in_flight:
                self.deadline_us = now + self.rto_us
            return
        if advance > self.in_flight:
            self.stats["acks_ignored"] += 1  # the peer lost our numbering: reopen
            self.stats["rehandshakes"] += 1
            self.synced = False
            self._send_syn(now)
            return
        if advance:
            _, sent, retx = self._tx[self.tx_una]
            if not retx:  # Karn: no samples from retransmitted frames
                self._rtt_sample((now - sent) & 0xFFFFFFFF)
            for _ in range(advance):
                del self._tx[self.tx_una]
                self.tx_una = (self.tx_una + 1) % SEQ_MOD
            self.deadline_us = None if self.in_flight == 0 else now + self.rto_us
        if nak:
            self.stats["naks_received"] += 1
            if self.in_flight:
                self._retransmit(now)

    def _on_synreq(self, now: int) -> None:
        if self.synced:
            self.synced = False
            self.stats["rehandshakes"] += 1
            self._send_syn(now)
        elif not self.syn_sent:
            self._send_syn(now)

    # -- receiving
    def _control(self, kind: int) -> None:
        seq = self.rx_next if kind in (ACK, NAK) else 0
        self._write(encode_frame(b"", seq, kind))

    def _on_frame(self, raw: bytes, now: int) -> None:
        frame = Frame.from_raw(raw)
        if not frame.valid:
            self.stats["header_errors"] += 1
            self._nak_once()
            return
        self.stats["rx_frames"] += 1
        if frame.kind in (ACK, NAK):
            self._on_ack(frame.seq, now, frame.kind == NAK)
            return
        if frame.kind == SYNREQ:
            self._on_synreq(now)
            return
        if frame.kind == SYN:
            if self.rx_next != frame.seq:
                self.stats["resyncs"] += 1
            self.rx_next = frame.seq
            self.rx_started = True
            self.nak_sent = False
            self._control(ACK)
            return
        if not self.rx_started:  # DATA before any SYN: we restarted, ask the peer to reopen
            self.stats["syn_requests"] += 1
            self._control(SYNREQ)
            return
        diff = (self.rx_next - frame.seq) % SEQ_MOD
        if diff == 0:
            self.rx_next = (self.rx_next + 1) % SEQ_MOD
            self.nak_sent = False
            self._rx.append(frame.payload)
            self._control(ACK)
        elif diff <= WINDOW:
            self.stats["duplicates"] += 1
            self._control(ACK)
        else:
            self.stats["out_of_order"] += 1
            self._nak_once()

    def _nak_once(self) -> None:
        if not self.rx_started:
            return  # no numbering of the peer's to NAK with yet
        if not self.nak_sent:
            self.nak_sent = True
            self.stats["naks_sent"] += 1
            self._control(NAK)

    def feed(self, data: bytes, now_us: int | None = None) -> None:
        """Process received bytes (normally :meth:`poll` reads them from the stream).
        Frames and parser errors are handled in stream order, as the C link does."""
        now = self.clock_us() if now_us is None else now_us
        for kind, raw in self.parser.events(data):
            if kind == "frame":
                self._on_frame(raw, now)
            else:
                self.stats[kind] += 1
                self._nak_once()

    def poll(self, now_us: int | None = None) -> None:
        """Read what the stream has, handle it, and retransmit on timeout."""
        now = self.clock_us() if now_us is None else now_us
        waiting = getattr(self.stream, "in_waiting", None)  # pyserial: never block
        if waiting is None:
            data = self.stream.read(4096)
        else:
            data = self.stream.read(waiting) if waiting else b""
        if len(data) > RX_BACKLOG_MAX:
            # More than the line carries between two polls: a flood, or a reader that fell
            # behind. Keep the newest bytes (resynchronise on them); the frames in the
            # dropped part were never acked, so their senders send them again.
            self.rx_dropped_bytes += len(data) - RX_BACKLOG_KEEP
            data = data[-RX_BACKLOG_KEEP:]
        if data:
            self.feed(data, now)
        if not self.synced and not self.syn_sent:
            self._send_syn(now)
            return
        if self.deadline_us is not None and ((now - self.deadline_us) & 0xFFFFFFFF) < (1 << 31):
            self.stats["timeouts"] += 1
            self.rto_us = min(self.rto_us * 2, RTO_MAX_US)
            if self.synced:
                self._retransmit(now)
            else:
                self._send_syn(now)

    def recv(self) -> bytes | None:
        """The next received payload (in order, exactly once), or None."""
        return self._rx.pop(0) if self._rx else None

    def recv_message(self) -> Message | None:
        payload = self.recv()
        return None if payload is None else decode_message(payload)

    def wait(self, timeout_s: float = 1.0) -> bytes:
        """Poll until a payload arrives; LinkError after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            self.poll()
            payload = self.recv()
            if payload is not None:
                return payload
            if time.monotonic() > end:
                raise LinkError(f"no frame received within {timeout_s} s "
                                f"({self.in_flight} unacked, stats {self.stats})")
            time.sleep(0.0005)
