"""The protocol spec model: ``shared/protocol.json`` read once, its message layouts, sizes
and fixed-point formats (the model ``tools/gen_protocol.py`` generates the C codec from)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from ..errors import InputError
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
    # struct has no 3-byte code: the codec packs an i24 as 3 bytes ("3s")
    "i24": ("3s", 3, "int32_t", -0x800000, 0x7FFFFF),
    "u32": ("I", 4, "uint32_t", 0, 0xFFFFFFFF),
    "i32": ("i", 4, "int32_t", -0x80000000, 0x7FFFFFFF),
}
#: fixed-point format -> fractional bits
FORMATS: dict[str, int] = {"q16_16": 16, "q2_30": 30, "q8_24": 24, "q8_8": 8, "q1_15": 15,
                           "q2_22": 22, "q3_13": 13}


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
