"""The message codec: :class:`Message` to and from payload bytes by the spec's layouts,
routing headers, and the bridge to the float IK's messages (:mod:`robomat.reference.ik`)."""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from ..errors import InputError
from .spec import BY_ID, LAYOUTS, SPEC, TYPES, Field, from_fixed, layout, to_fixed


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
             defaults: dict[str, int]) -> list[int | bytes]:
    out: list[int | bytes] = []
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
        if f.type == "i24":  # struct packs it as 3 bytes ("3s")
            vs = [x.to_bytes(3, "little", signed=True) for x in vs]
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


def _unflatten(fields: Iterable[Field], flat: tuple[Any, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    i = 0
    for f in fields:
        vs = list(flat[i:i + f.count])
        if f.type == "i24":  # unpacked as 3 bytes ("3s")
            vs = [int.from_bytes(b, "little", signed=True) for b in vs]
        out[f.name] = vs if f.count > 1 else vs[0]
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
                    position_only: bool = False, straight_start: bool = False,
                    symmetric: bool = True) -> bytes:
    """IK_GOAL payload: unit quaternion (w, x, y, z) and position [m], saturated to format;
    IK_GOAL_PLANAR when the rounded goal is a turn about y with a position in the x-z plane
    (the same values in fewer bytes: the goal travels ahead of the first forward pass, so
    it must not be the larger frame). ``straight_start``: every node starts straight
    (kappa = tau = 0), so the solve skips its first backward pass; ``symmetric``: every
    pass solves (IK_FORWARD / IK_BACKWARD; False: the forward-only schedule, IK_PREFIX /
    IK_SUFFIX) (docs/node.md)."""
    q = [_q(v, "q2_30") for v in quat]
    pos = [_q(v, "q16_16") for v in position]
    flags = (int(planar) | int(position_only) << 1 | int(straight_start) << 2
             | int(symmetric) << 3)
    if q[1] == 0 and q[3] == 0 and pos[1] == 0:
        return encode_message("IK_GOAL_PLANAR", quat=[q[0], q[2]], pos=[pos[0], pos[2]],
                              flags=flags)
    return encode_message("IK_GOAL", quat=q, pos=pos, flags=flags)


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
