"""The neighbour link protocol, host side: message codec, framing, streaming parser, reliable link.

Everything here is built at import time from ``shared/protocol.json``, the one declaration
that ``tools/gen_protocol.py`` also turns into the firmware's ``rm_msgs.h`` (and
``docs/protocol.md``), so the C and the Python codec cannot drift apart (a test also runs
both on every message).

Frame (Klipper style): ``<len u8><seq u8><payload><crc16 big-endian><sync 0x7E>``; ``len``
counts the whole frame (5..64). The high nibble of ``seq`` is the frame kind (DATA, ACK,
NAK, SYN), the low nibble a 4-bit sequence number. The CRC is CRC-16/CCITT-FALSE over
len, seq and payload. Messages: the payload's first byte is the message id; fields are
little-endian; routed messages carry ``dst`` (u16) and ``hops`` (u8) right after the id.

Decoded messages are :class:`Message` objects holding raw integers (the wire values): a
``q16_16`` field holds ``round(x * 65536)``; :func:`to_fixed` / :func:`from_fixed` convert.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from ..errors import InputError, LinkError
from ..paths import SHARED

PROTOCOL_PATH = SHARED / "protocol.json"
SPEC: dict[str, Any] = json.loads(PROTOCOL_PATH.read_text())

VERSION: int = SPEC["version"]
SYNC: int = SPEC["frame"]["sync"]
FRAME_MIN: int = SPEC["frame"]["min_len"]
FRAME_MAX: int = SPEC["frame"]["max_len"]
PAYLOAD_MAX: int = SPEC["frame"]["max_payload"]
WINDOW: int = SPEC["frame"]["window"]
TX_BYTES: int = SPEC["frame"]["tx_bytes"]  # payload bytes the window holds together
FRAME_OVERHEAD = FRAME_MIN  # len + seq + crc16 + sync
SEQ_MOD = 16
KINDS: dict[str, int] = {k: v["value"] for k, v in SPEC["frame"]["kinds"].items()}
DATA, ACK, NAK, SYN = KINDS["DATA"], KINDS["ACK"], KINDS["NAK"], KINDS["SYN"]
SYNREQ = KINDS["SYNREQ"]
KIND_NAMES = {v: k for k, v in KINDS.items()}
BROADCAST: int = SPEC["routing"]["broadcast"]
HOST: int = SPEC["routing"]["host"]
ENUMS: dict[str, dict[str, int]] = {k: dict(v["values"]) for k, v in SPEC["enums"].items()}

#: wire type -> (struct code, bytes, C type, min, max)
TYPES: dict[str, tuple[str, int, str, int, int]] = {
    "u8": ("B", 1, "uint8_t", 0, 0xFF),
    "i8": ("b", 1, "int8_t", -0x80, 0x7F),
    "u16": ("H", 2, "uint16_t", 0, 0xFFFF),
    "i16": ("h", 2, "int16_t", -0x8000, 0x7FFF),
    "u32": ("I", 4, "uint32_t", 0, 0xFFFFFFFF),
    "i32": ("i", 4, "int32_t", -0x80000000, 0x7FFFFFFF),
}
#: fixed-point format -> fractional bits
FORMATS: dict[str, int] = {"q16_16": 16, "q2_30": 30, "q8_24": 24, "q8_8": 8, "q1_15": 15}


# --------------------------------------------------------------------------- layouts


@dataclass(frozen=True)
class Field:
    """One field: ``count`` > 1 means a fixed array of that many elements."""

    name: str
    type: str
    count: int = 1
    format: str | None = None
    unit: str | None = None
    enum: str | None = None
    doc: str = ""

    @property
    def size(self) -> int:
        return TYPES[self.type][1] * self.count

    @property
    def code(self) -> str:
        return TYPES[self.type][0] * self.count


@dataclass(frozen=True)
class ItemGroup:
    """Variable-length tail: ``count_field`` items of struct ``type``, at most ``max``."""

    name: str
    type: str
    count_field: str
    max: int
    fields: tuple[Field, ...]
    doc: str = ""

    @property
    def item_size(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def code(self) -> str:
        return "".join(f.code for f in self.fields)


@dataclass(frozen=True)
class Layout:
    """The wire layout of one message (payload = id byte, routing header, fields, items)."""

    name: str
    id: int
    routed: bool
    doc: str
    fields: tuple[Field, ...]
    items: ItemGroup | None

    @property
    def header(self) -> tuple[Field, ...]:
        """Fields every routed message starts with (after the id)."""
        if not self.routed:
            return ()
        return (Field("dst", "u16", doc="destination node index (0xFFFF all, 0xFFFE host)"),
                Field("hops", "u8", doc="hops travelled so far"))

    @property
    def all_fields(self) -> tuple[Field, ...]:
        return self.header + self.fields

    @property
    def fixed_size(self) -> int:
        """Payload bytes without items, id byte included."""
        return 1 + sum(f.size for f in self.all_fields)

    @property
    def max_size(self) -> int:
        return self.fixed_size + (self.items.item_size * self.items.max if self.items else 0)

    def size(self, count: int = 0) -> int:
        if self.items is None:
            if count:
                raise InputError(f"{self.name} has no items; count={count} must be 0")
            return self.fixed_size
        if not 0 <= count <= self.items.max:
            raise InputError(f"{self.name}: count={count} outside 0..{self.items.max}")
        return self.fixed_size + self.items.item_size * count

    @property
    def fixed_code(self) -> str:
        return "<B" + "".join(f.code for f in self.all_fields)


def _field(d: dict[str, Any]) -> Field:
    if d["type"] not in TYPES:
        raise ValueError(f"protocol.json: field {d['name']!r} has unknown type {d['type']!r}")
    if d.get("format") is not None and d["format"] not in FORMATS:
        raise ValueError(f"protocol.json: field {d['name']!r}: unknown format {d['format']!r}")
    return Field(d["name"], d["type"], int(d.get("count", 1)), d.get("format"), d.get("unit"),
                 d.get("enum"), d.get("doc", ""))


def build_layouts(spec: dict[str, Any]) -> dict[str, Layout]:
    """Check the declaration and build every message's layout (raises ValueError)."""
    items = {name: tuple(_field(f) for f in d["fields"]) for name, d in spec["items"].items()}
    item_docs = {name: d.get("doc", "") for name, d in spec["items"].items()}
    out: dict[str, Layout] = {}
    ids: set[int] = set()
    for m in spec["messages"]:
        name = m["name"]
        if not m.get("doc"):
            raise ValueError(f"protocol.json: message {name} has no doc string")
        if m["id"] in ids or not 1 <= m["id"] <= 255:
            raise ValueError(f"protocol.json: message {name} id {m['id']} duplicate or not 1..255")
        ids.add(m["id"])
        fields = tuple(_field(f) for f in m["fields"])
        for f in fields:
            if f.enum is not None and f.enum not in spec["enums"]:
                raise ValueError(f"protocol.json: {name}.{f.name} names unknown enum {f.enum!r}")
        group = None
        if "items" in m:
            g = m["items"]
            counts = [f for f in fields if f.name == g["count_field"]]
            if not counts or counts[0].type != "u8" or counts[0].count != 1:
                raise ValueError(f"protocol.json: {name}: count field {g['count_field']!r} "
                                 "must be a scalar u8 field of the message")
            if g["type"] not in items:
                raise ValueError(f"protocol.json: {name}: unknown item type {g['type']!r}")
            group = ItemGroup(g["name"], g["type"], g["count_field"], int(g["max"]),
                              items[g["type"]], item_docs[g["type"]])
        layout = Layout(name, int(m["id"]), bool(m["routed"]), m["doc"], fields, group)
        if layout.max_size > spec["frame"]["max_payload"]:
            raise ValueError(f"protocol.json: {name} needs {layout.max_size} payload bytes at "
                             f"most, over the limit of {spec['frame']['max_payload']}")
        names = [f.name for f in layout.all_fields] + ([group.name] if group else [])
        if len(set(names)) != len(names):
            raise ValueError(f"protocol.json: {name} has duplicate field names {names}")
        out[name] = layout
    return out


LAYOUTS: dict[str, Layout] = build_layouts(SPEC)
BY_ID: dict[int, Layout] = {lay.id: lay for lay in LAYOUTS.values()}
MESSAGE_IDS: dict[str, int] = {name: lay.id for name, lay in LAYOUTS.items()}


def example(name: str) -> dict[str, Any] | None:
    """The declaration's representative field values of message ``name`` (raw integers)."""
    for m in SPEC["messages"]:
        if m["name"] == name:
            return m.get("example")
    raise InputError(f"unknown message {name!r}")


def layout(name: str) -> Layout:
    try:
        return LAYOUTS[name]
    except KeyError:
        raise InputError(f"unknown message {name!r}; known: {', '.join(LAYOUTS)}") from None


def payload_size(name: str, count: int = 0) -> int:
    """Frame payload bytes of message ``name`` with ``count`` items, the id byte included."""
    return layout(name).size(count)


def body_size(name: str, count: int = 0) -> int:
    """Bytes after the id byte (what robomat.reference.ik counts as the logical message size)."""
    return payload_size(name, count) - 1


def frame_size(name: str, count: int = 0) -> int:
    """Bytes on the wire for one frame carrying the message (payload + 5 bytes overhead)."""
    return payload_size(name, count) + FRAME_OVERHEAD


def to_fixed(value: float, fmt: str) -> int:
    """Real value -> raw integer of fixed-point format ``fmt`` (rounded to nearest)."""
    return round(value * (1 << FORMATS[fmt]))


def from_fixed(raw: int, fmt: str) -> float:
    return raw / (1 << FORMATS[fmt])


# --------------------------------------------------------------------------- messages


@dataclass
class Message:
    """A decoded message: its name and raw integer fields (arrays as lists, items as dicts)."""

    name: str
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> int:
        return LAYOUTS[self.name].id

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def _check(msg: str, f: Field, value: Any) -> None:
    lo, hi = TYPES[f.type][3], TYPES[f.type][4]
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{msg}.{f.name}: {value!r} is not an integer")
    if not lo <= value <= hi:
        raise InputError(f"{msg}.{f.name}: {value} outside {f.type} range {lo}..{hi}")


def _flatten(msg: str, fields: Iterable[Field], values: dict[str, Any],
             defaults: dict[str, int]) -> list[int]:
    out: list[int] = []
    for f in fields:
        if f.name in values:
            v = values[f.name]
        elif f.name in defaults:
            v = defaults[f.name]
        else:
            raise InputError(f"{msg}: field {f.name!r} missing")
        vs = list(v) if f.count > 1 else [v]
        if len(vs) != f.count:
            raise InputError(f"{msg}.{f.name}: {len(vs)} values, expected {f.count}")
        for x in vs:
            _check(msg, f, x)
        out.extend(vs)
    return out


def encode_message(name: str, fields: dict[str, Any] | None = None, **kw: Any) -> bytes:
    """Payload bytes of message ``name`` (id first). Routed messages default ``hops`` to 0;
    the item count field is set from the length of the item list."""
    lay = layout(name)
    values = {**(fields or {}), **kw}
    defaults: dict[str, int] = {"hops": 0} if lay.routed else {}
    items: list[dict[str, Any]] = []
    if lay.items is not None:
        items = list(values.get(lay.items.name, []))
        if len(items) > lay.items.max:
            raise InputError(f"{name}.{lay.items.name}: {len(items)} items, at most "
                             f"{lay.items.max}")
        given = values.get(lay.items.count_field)
        if given is not None and given != len(items):
            raise InputError(f"{name}.{lay.items.count_field}={given} but "
                             f"{len(items)} items given")
        values[lay.items.count_field] = len(items)
    known = {f.name for f in lay.all_fields} | ({lay.items.name} if lay.items else set())
    unknown = set(values) - known
    if unknown:
        raise InputError(f"{name}: unknown field(s) {sorted(unknown)}; known {sorted(known)}")
    out = struct.pack(lay.fixed_code, lay.id, *_flatten(name, lay.all_fields, values, defaults))
    if lay.items is not None:
        code = "<" + lay.items.code
        for item in items:
            out += struct.pack(code, *_flatten(f"{name}.{lay.items.name}[]", lay.items.fields,
                                               item, {}))
    return out


def _unflatten(fields: Iterable[Field], flat: tuple[int, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    i = 0
    for f in fields:
        if f.count > 1:
            out[f.name] = list(flat[i:i + f.count])
        else:
            out[f.name] = flat[i]
        i += f.count
    return out


def decode_message(payload: bytes) -> Message:
    """Message from payload bytes; InputError on an unknown id or a wrong length
    (the length must match the layout exactly, items included)."""
    payload = bytes(payload)
    if not payload:
        raise InputError("empty payload: no message id")
    lay = BY_ID.get(payload[0])
    if lay is None:
        raise InputError(f"unknown message id {payload[0]}")
    if len(payload) < lay.fixed_size:
        raise InputError(f"{lay.name}: {len(payload)} bytes, needs at least {lay.fixed_size}")
    flat = struct.unpack_from(lay.fixed_code, payload)
    values = _unflatten(lay.all_fields, flat[1:])
    count = 0
    if lay.items is not None:
        count = values[lay.items.count_field]
        if count > lay.items.max:
            raise InputError(f"{lay.name}: count {count} over the maximum {lay.items.max}")
    expected = lay.fixed_size + (lay.items.item_size * count if lay.items else 0)
    if len(payload) != expected:
        raise InputError(f"{lay.name}: {len(payload)} bytes, expected {expected}")
    if lay.items is not None:
        code = "<" + lay.items.code
        items = []
        for k in range(count):
            raw = struct.unpack_from(code, payload, lay.fixed_size + k * lay.items.item_size)
            items.append(_unflatten(lay.items.fields, raw))
        del values[lay.items.count_field]
        values[lay.items.name] = items
    return Message(lay.name, values)


def is_routed(payload: bytes) -> bool:
    """True if the payload's message carries the routing header (dst u16, hops u8)."""
    lay = BY_ID.get(payload[0]) if payload else None
    return bool(lay and lay.routed)


def route_of(payload: bytes) -> tuple[int, int] | None:
    """(dst, hops) of a routed payload, read without decoding it; None if not routed."""
    if not is_routed(payload) or len(payload) < 4:
        return None
    return payload[1] | payload[2] << 8, payload[3]


def forwarded(payload: bytes) -> bytes:
    """The payload as the next node forwards it: hops + 1 (saturating at 255)."""
    if route_of(payload) is None:
        raise InputError(f"message id {payload[:1].hex() or 'none'} is not routed")
    return payload[:3] + bytes((min(payload[3] + 1, 0xFF),)) + payload[4:]


# ----------------------------------------------------------------- robomat.reference.ik bridge

ERROR_UNMEASURED = 0xFFFFFFFF  # IK_SUFFIX.error before the first measurement


def _q(value: float, fmt: str, signed: bool = True) -> int:
    raw = to_fixed(float(value), fmt)
    lo, hi = (-0x80000000, 0x7FFFFFFF) if signed else (0, 0xFFFFFFFE)
    return min(max(raw, lo), hi)


def _pairs(values: Iterable[tuple[float, float]]) -> list[dict[str, int]]:
    return [{"kappa": _q(k, "q16_16"), "tau": _q(t, "q16_16")} for k, t in values]


def ik_goal_payload(quat: Iterable[float], position: Iterable[float], planar: bool = False,
                    position_only: bool = False) -> bytes:
    """IK_GOAL payload: unit quaternion (w, x, y, z) and position [m], saturated to format."""
    return encode_message("IK_GOAL", quat=[_q(v, "q2_30") for v in quat],
                          pos=[_q(v, "q16_16") for v in position],
                          flags=int(planar) | int(position_only) << 1)


def ik_payload(msg: Any) -> bytes:
    """IK_PREFIX / IK_SUFFIX payload of a ``robomat.reference.ik.PrefixMsg`` / ``SuffixMsg``
    (floats in, saturated and rounded to the wire formats; an infinite or NaN error = not
    measured)."""
    from ..reference import ik

    quat = [_q(v, "q2_30") for v in msg.quat]
    pos = [_q(v, "q16_16") for v in msg.position]
    if isinstance(msg, ik.PrefixMsg):
        return encode_message("IK_PREFIX", quat=quat, pos=pos, sweep=msg.sweep,
                              pairs=_pairs(msg.window))
    if isinstance(msg, ik.SuffixMsg):
        err = float(msg.error)
        error = ERROR_UNMEASURED if not err < float("inf") else _q(err, "q8_24", signed=False)
        return encode_message("IK_SUFFIX", quat=quat, pos=pos, error=error, sweep=msg.sweep,
                              flags=int(bool(msg.done)), pairs=_pairs(msg.ahead))
    raise InputError(f"ik_payload needs an ik.PrefixMsg or ik.SuffixMsg, got {type(msg)}")


def ik_from_message(message: Message) -> Any:
    """``robomat.reference.ik.PrefixMsg`` / ``SuffixMsg`` from a decoded IK_PREFIX / IK_SUFFIX."""
    import numpy as np

    from ..reference import ik

    f = message.fields
    quat = np.array([from_fixed(v, "q2_30") for v in f["quat"]])
    pos = np.array([from_fixed(v, "q16_16") for v in f["pos"]])
    pairs = [(from_fixed(p["kappa"], "q16_16"), from_fixed(p["tau"], "q16_16"))
             for p in f["pairs"]] if "pairs" in f else []
    if message.name == "IK_PREFIX":
        return ik.PrefixMsg(quat, pos, pairs, f["sweep"])
    if message.name == "IK_SUFFIX":
        error = (float("inf") if f["error"] == ERROR_UNMEASURED
                 else from_fixed(f["error"], "q8_24"))
        return ik.SuffixMsg(quat, pos, pairs, error, bool(f["flags"] & 1), f["sweep"])
    raise InputError(f"{message.name} is not IK_PREFIX or IK_SUFFIX")


def _check_examples() -> None:
    for m in SPEC["messages"]:
        if "example" in m:
            try:
                encode_message(m["name"], m["example"])
            except InputError as exc:
                raise ValueError(f"protocol.json: example of {m['name']}: {exc}") from None


_check_examples()


# --------------------------------------------------------------------------- frames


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


# --------------------------------------------------------------------------- reliable link

RTO_MIN_US: int = SPEC["frame"]["rto_us"]["min"]
RTO_MAX_US: int = SPEC["frame"]["rto_us"]["max"]
RTO_INIT_US: int = SPEC["frame"]["rto_us"]["initial"]
RTO_GRANULARITY_US: int = SPEC["frame"]["rto_us"]["granularity"]  # RFC 6298's G

#: A poll that finds more than this waiting (1.4 s of a 115200-baud line: far more than
#: arrives between two polls of a host that keeps up) keeps only the newest RX_BACKLOG_KEEP
#: bytes, so a flood costs the reader one read, not seconds of parsing behind it.
RX_BACKLOG_MAX = 16384
RX_BACKLOG_KEEP = 1024

LINK_COUNTERS = ("tx_frames", "rx_frames", "retransmits", "timeouts", "crc_errors",
                 "length_errors", "sync_errors", "header_errors", "duplicates", "out_of_order",
                 "naks_sent", "naks_received", "resyncs", "acks_ignored", "syn_requests",
                 "rehandshakes")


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
