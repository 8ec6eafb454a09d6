"""The host's end of the link: the firmware's own ``rm_link.c`` (through cffi) over a byte stream.

Klipper's host runs its serial queue in C (``klippy/chelper/serialqueue.c``) for the same
reason: one implementation of the link, the one the nodes run, so the host cannot drift from
the firmware. :class:`robomat.protocol.Link`, the Python twin, stays as the test oracle
(``tests/test_link_reliable.py`` holds the two rule for rule equal); production uses this.

What is host-only lives here, around the C link, not in it (``rm_link.c`` is also linked
into the chain bootloader, which has no flash to spare): reading the stream without
blocking, the flood guard, writing what the link's ``uart_write`` produced, counters that do
not wrap, and the line's noise figure.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .. import _native, facts
from ..errors import InputError, LinkError
from ..protocol import PAYLOAD_MAX, RX_BACKLOG_KEEP, RX_BACKLOG_MAX, TX_BYTES, WINDOW, ByteStream
from .codec import CLink

__all__ = ["HostLink"]

_RM_ERR_INVAL = int(facts.Err.INVAL)
_RM_ERR_FULL = int(facts.Err.FULL)
_READ_MAX = 4096  # bytes per read from a stream that reports no in_waiting
#: Bytes per call into C between two foldings of its counters: no counter moves by more than
#: one per byte received, so none can wrap (2^16) unseen.
_FOLD_BYTES = RX_BACKLOG_MAX


def _counter_bits(ffi: Any) -> dict[str, int]:
    """Width of each rm_link_stats_t field in the C build (uint16_t or uint32_t)."""
    fields = dict(ffi.typeof("rm_link_stats_t").fields)
    return {name: 8 * ffi.sizeof(fields[name].type) for name in facts.LINK_STAT_FIELDS}


class HostLink:
    """One ``rm_link_t`` port driven from the host, over ``stream``.

    ``stream`` is anything with ``write(bytes)`` and ``read(n)``: a pyserial port (only
    ``in_waiting`` bytes are read, so :meth:`poll` never blocks), or an object whose ``read``
    returns what is available. Times are integer microseconds from ``clock_us`` (default:
    the monotonic clock), handed to the C link modulo 2^32 (it compares them wrapping).

    The C link writes through a ``uart_write`` that takes every byte (so ``tx_short`` stays
    0); those bytes go to the stream after each call into C, in the order the link wrote
    them, as the Python link wrote its frames.
    """

    def __init__(self, stream: ByteStream,
                 clock_us: Callable[[], int] | None = None) -> None:
        self.stream = stream
        self.clock_us = clock_us or (lambda: time.monotonic_ns() // 1000)
        self._c = CLink(now_us=self._now32(None))
        native = _native.load()
        self._ffi, self._lib = native.ffi, native.lib
        # rm_link_poll's flags, as ints (a simulator asks poll_due_us at every wake)
        self._ACK_DUE = int(self._lib.RM_LINK_ACK_DUE)
        self._OPENING = int(self._lib.RM_LINK_SYNCED | self._lib.RM_LINK_SYN_SENT)
        # A second copy of the firmware's parser, fed the same bytes, hands out each frame
        # the link's parser finds (rm_link_rx consumes control frames silently): the line's
        # noise is what is left over.
        self._shadow = self._ffi.new("rm_frame_parser_t *")
        self._lib.rm_frame_parser_init(self._shadow)
        self._flen = self._ffi.new("uint8_t *")
        self._bits = _counter_bits(self._ffi)
        self._raw = dict.fromkeys(facts.LINK_STAT_FIELDS, 0)
        #: rm_link_t's counters, widened: the C ones wrap at 2^16 (2^32 for frames), these
        #: count since this link started (folded in after every call into C).
        self.stats: dict[str, int] = dict.fromkeys(facts.LINK_STAT_FIELDS, 0)
        self.rx_bytes = 0          # bytes handed to rm_link_rx
        self.rx_frame_bytes = 0    # of those, bytes inside frames that passed length/sync/CRC
        self.rx_dropped_bytes = 0  # flood backlog skipped unread (RX_BACKLOG_MAX)
        self._rx: deque[bytes] = deque()

    def _now32(self, now_us: int | None) -> int:
        return (self.clock_us() if now_us is None else now_us) & 0xFFFFFFFF

    def _flush(self) -> None:
        """What the C link wrote, to the stream; then its counters, widened."""
        out = self._c.take_output()
        if out:
            self.stream.write(out)
        raw = self._c.stats
        for name, value in raw.items():
            self.stats[name] += (value - self._raw[name]) % (1 << self._bits[name])
        self._raw = raw

    # -- sending
    @property
    def in_flight(self) -> int:
        return self._c.in_flight

    @property
    def rto_us(self) -> int:
        return self._c.rto_us

    @property
    def synced(self) -> bool:
        """The peer acked our SYN: DATA flows."""
        return bool(self._c.raw.flags & self._lib.RM_LINK_SYNCED)

    @property
    def syn_sent(self) -> bool:
        """Our SYN is out (the timer retransmits it until it is acked)."""
        return bool(self._c.raw.flags & self._lib.RM_LINK_SYN_SENT)

    @property
    def deadline_us(self) -> int | None:
        """When the oldest unacked frame (or the SYN) times out, on ``clock_us``'s scale,
        or None when no timer is armed. The C deadline is 32-bit, so it is placed within
        2^31 us of now (the simulator's clock runs past 2^32 us in a long run)."""
        return self._deadline_near(self.clock_us())

    def _deadline_near(self, now_us: int) -> int | None:
        """deadline_us placed within 2^31 us of ``now_us`` (rm_link_poll's wrapping compare)."""
        raw = self._c.raw
        if not raw.flags & self._lib.RM_LINK_TIMER:
            return None
        ahead = (int(raw.deadline_us) - now_us) & 0xFFFFFFFF
        return now_us + (ahead - (1 << 32) if ahead >= 1 << 31 else ahead)

    def can_send(self, length: int = 1) -> bool:
        """Whether :meth:`send` takes a ``length``-byte payload now (window and ring)."""
        if not 0 <= length <= 0xFFFF:  # rm_link_can_send's length is a uint16_t
            return False
        return bool(self._lib.rm_link_can_send(self._c.raw, length))

    def send(self, payload: bytes, now_us: int | None = None) -> None:
        """Queue and transmit one payload: LinkError when the window or the ring is full,
        InputError when its length is outside 1..PAYLOAD_MAX."""
        if len(payload) > 0xFFFF:  # rm_link_send's length is a uint16_t
            raise InputError(f"payload of {len(payload)} bytes outside 1..{PAYLOAD_MAX}")
        err = self._c.send(bytes(payload), self._now32(now_us))
        self._flush()
        if err == _RM_ERR_INVAL:
            raise InputError(f"payload of {len(payload)} bytes outside 1..{PAYLOAD_MAX}")
        if err == _RM_ERR_FULL:
            raise LinkError(f"link window full ({self.in_flight} of {WINDOW} frames, "
                            f"{len(payload)} more bytes over {TX_BYTES} unacknowledged)")
        if err:
            raise LinkError(f"rm_link_send failed with {facts.ERR_NAMES.get(err, err)}")

    # -- receiving
    @property
    def noise_bytes(self) -> int:
        """Bytes received (after the flood guard) that are not part of a frame with a good
        length, sync and CRC, nor of the frame still arriving: line noise, the debris of
        corrupt frames, and idle-fill 0x7E (which no robomat sender writes)."""
        return self.rx_bytes - self.rx_frame_bytes - int(self._shadow.pos)

    def _frame_bytes(self, data: bytes) -> int:
        """Bytes of the good frames the shadow parser completes with ``data``."""
        buf = self._ffi.from_buffer(data)
        used = total = 0
        while True:
            used += self._lib.rm_frame_feed(self._shadow, buf + used, len(data) - used,
                                            self._flen)
            if self._flen[0]:
                total += self._flen[0]
            elif used >= len(data):  # and the re-scan queue is empty: no frame came out
                return total

    def feed(self, data: bytes, now_us: int | None = None) -> None:
        """Handle received bytes (normally :meth:`poll` reads them from the stream): the
        payloads they complete go to :meth:`recv`, the ACKs they call for to the stream."""
        data = bytes(data)
        now = self._now32(now_us)
        for at in range(0, len(data), _FOLD_BYTES):
            part = data[at:at + _FOLD_BYTES]
            self.rx_bytes += len(part)
            self.rx_frame_bytes += self._frame_bytes(part)
            self._rx.extend(self._c.feed(part, now))
            self._flush()

    def poll(self, now_us: int | None = None) -> None:
        """Read what the stream has, handle it, and retransmit on timeout (rm_link_poll)."""
        now = self._now32(now_us)
        waiting = getattr(self.stream, "in_waiting", None)  # pyserial: never block
        if waiting is None:
            data = self.stream.read(_READ_MAX)
        else:
            data = self.stream.read(waiting) if waiting else b""
        if len(data) > RX_BACKLOG_MAX:
            # More than the line carries between two polls: a flood, or a reader that fell
            # behind. Keep the newest bytes (resynchronise on them); the frames in the
            # dropped part were never acked, so their senders send them again.
            self.rx_dropped_bytes += len(data) - RX_BACKLOG_KEEP
            data = data[-RX_BACKLOG_KEEP:]
        if not data:
            due = self._link_due_us(now)
            if due is None or due > now:
                return  # rm_link_poll would do nothing, and nothing came to feed it
        self.feed(data, now)
        self._c.poll(now)
        self._flush()

    def poll_due_us(self, now_us: int | None = None) -> int | None:
        """When :meth:`poll` next has something to do, on ``clock_us``'s scale (``now_us``
        defaults to it): now while bytes wait on the stream (or the stream cannot say), a
        received payload waits for :meth:`recv`, an ACK or NAK is due, or the link is not
        opening yet (no SYN out); else the retransmission deadline, or None with no timer
        armed. Those are the only things ``rm_link_poll`` acts on, so a poll before this time
        changes nothing (a simulator skips it)."""
        now = self.clock_us() if now_us is None else now_us
        waiting = getattr(self.stream, "in_waiting", None)
        if waiting is None or waiting or self._rx:
            return now
        return self._link_due_us(now)

    def _link_due_us(self, now_us: int) -> int | None:
        """When ``rm_link_poll`` next acts (see :meth:`poll_due_us`), bytes aside."""
        flags = self._c.raw.flags
        if flags & self._ACK_DUE or not flags & self._OPENING:
            return now_us
        return self._deadline_near(now_us)

    def needs_poll(self, now_us: int | None = None) -> bool:
        """Whether :meth:`poll` would do anything at ``now_us`` (see :meth:`poll_due_us`)."""
        now = self.clock_us() if now_us is None else now_us
        due = self.poll_due_us(now)
        return due is not None and due <= now

    def recv(self) -> bytes | None:
        """The next received payload (in order, exactly once), or None."""
        return self._rx.popleft() if self._rx else None

    @property
    def c_link(self) -> Any:
        """The ``rm_link_t *`` (cffi) this drives, for tests that read its state."""
        return self._c.raw
