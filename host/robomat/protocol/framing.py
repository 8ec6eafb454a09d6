"""Frames on the wire: CRC-16/CCITT-FALSE, frame encoding and the streaming parser that
resynchronises on the sync byte."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from ..errors import InputError
from .spec import (
    ACK,
    DATA,
    FRAME_MAX,
    FRAME_MIN,
    FRAME_OVERHEAD,
    KIND_NAMES,
    KINDS,
    NAK,
    PAYLOAD_MAX,
    SEQ_MOD,
    SYN,
    SYNC,
    SYNREQ,
)


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, MSB first, no final xor."""
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[(crc >> 8) ^ b]
    return crc


def encode_frame(payload: bytes, seq: int, kind: int = DATA) -> bytes:
    """One frame. DATA needs a 1..59-byte payload, ACK/NAK/SYN an empty one; seq 0..15."""
    payload = bytes(payload)
    if kind not in KIND_NAMES:
        raise InputError(f"frame kind 0x{kind:02x} not one of {KINDS}")
    if not 0 <= seq < SEQ_MOD:
        raise InputError(f"seq {seq} outside 0..15")
    if kind == DATA and not 1 <= len(payload) <= PAYLOAD_MAX:
        raise InputError(f"payload of {len(payload)} bytes outside 1..{PAYLOAD_MAX}")
    if kind != DATA and payload:
        raise InputError(f"{KIND_NAMES[kind]} frames carry no payload ({len(payload)} given)")
    head = bytes((len(payload) + FRAME_OVERHEAD, kind | seq)) + payload
    return head + crc16(head).to_bytes(2, "big") + bytes((SYNC,))


@dataclass(frozen=True)
class Frame:
    """A frame that passed length, CRC and sync checks. ``valid`` is False when its header
    breaks the kind rules (unknown kind, payload on ACK/NAK, none on DATA)."""

    kind: int
    seq: int
    payload: bytes

    @property
    def valid(self) -> bool:
        if self.kind == DATA:
            return len(self.payload) >= 1
        return self.kind in (ACK, NAK, SYN, SYNREQ) and not self.payload

    @classmethod
    def from_raw(cls, raw: bytes) -> Frame:
        return cls(raw[1] & 0xF0, raw[1] & 0x0F, bytes(raw[2:-3]))


PARSER_COUNTERS = ("frames", "length_errors", "sync_errors", "crc_errors")


class FrameParser:
    """Streaming frame parser with the firmware's exact resynchronisation rule.

    Bytes arrive one at a time or in chunks. A frame starts with its length byte; 0x7E where
    a length is expected is idle fill and skipped. On any error (length outside 5..64, last
    byte not 0x7E, CRC mismatch) the error is counted and parsing restarts just after the
    first 0x7E inside the failed bytes (so a frame swallowed by a bogus length is still
    found), or, if there is none, after the next 0x7E of the stream.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._hunting = False
        self.stats: dict[str, int] = dict.fromkeys(PARSER_COUNTERS, 0)
        #: bytes that were neither part of a valid frame nor idle fill (line noise)
        self.noise_bytes = 0
        #: bytes examined, re-scans included: at most 64 per input byte by construction
        #: (a failed frame's bytes are re-scanned once), so a flood of garbage costs time
        #: linear in its length (tests/test_protocol.py holds it there)
        self.scanned_bytes = 0

    def feed(self, data: bytes | bytearray | Iterable[int]) -> list[bytes]:
        """Raw frames (len byte .. sync byte) completed by ``data``, in order."""
        return [raw for kind, raw in self.events(data) if kind == "frame"]

    def events(self, data: bytes | bytearray | Iterable[int]) -> Iterator[tuple[str, bytes]]:
        """``("frame", raw)`` and ``(counter name, failed bytes)`` in stream order."""
        # Segments still to scan, the next one last: a failed frame's bytes after its first
        # 0x7E go on top (at most 63 of them), so nothing behind them is ever copied.
        todo: list[tuple[bytes, int]] = [(bytes(data), 0)]
        buf = self._buf
        while todo:
            seg, i = todo.pop()
            end = len(seg)
            while i < end:
                if self._hunting:
                    k = seg.find(SYNC, i)
                    skipped = (end if k < 0 else k + 1) - i
                    self.scanned_bytes += skipped
                    self.noise_bytes += skipped - (0 if k < 0 else 1)
                    if k < 0:
                        i = end
                        break
                    i = k + 1
                    self._hunting = False
                    continue
                b = seg[i]
                i += 1
                self.scanned_bytes += 1
                if not buf:
                    if b == SYNC:
                        continue
                    if not FRAME_MIN <= b <= FRAME_MAX:
                        err, failed = "length_errors", bytes((b,))
                    else:
                        buf.append(b)
                        continue
                else:
                    buf.append(b)
                    if len(buf) < buf[0]:
                        continue
                    failed = bytes(buf)
                    buf.clear()
                    if b != SYNC:
                        err = "sync_errors"
                    elif crc16(failed[:-3]) != int.from_bytes(failed[-3:-1], "big"):
                        err = "crc_errors"
                    else:
                        self.stats["frames"] += 1
                        yield "frame", failed
                        continue
                self.stats[err] += 1
                yield err, failed
                k = failed.find(SYNC, 1)
                if k < 0:
                    self.noise_bytes += len(failed)
                    self._hunting = True
                else:
                    self.noise_bytes += k + 1
                    todo.append((seg, i))
                    todo.append((failed[k + 1:], 0))
                    break
