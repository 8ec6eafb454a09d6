"""The C link codec (``rm_link.c``, generated ``rm_msgs.h``) run from Python through cffi.

Same shapes as :mod:`robomat.protocol` (which is the pure-Python twin), so tests can hold
one against the other: :func:`encode_message` / :func:`decode_message` fill and read the
generated C structs, :func:`encode_frame` and :class:`CFrameParser` run the firmware's
framing, :class:`CLink` one firmware link port (its UART output collected in a buffer).
"""

from __future__ import annotations

from typing import Any

from .. import _native, facts
from .. import protocol as P
from ..errors import InputError

__all__ = ["CFrameParser", "CLink", "c_crc16", "c_decode_frames", "c_decode_message",
           "c_encode_frame", "c_encode_message", "c_is_routed", "c_message_size"]


_SLICE = 4096  # bytes per call into C (its lengths are uint16)


def _m() -> Any:
    return _native.load()


def c_crc16(data: bytes, crc: int = 0xFFFF) -> int:
    m = _m()
    return int(m.lib.rm_crc16(crc, data, len(data)))


def c_encode_frame(payload: bytes, seq: int, kind: int = P.DATA) -> bytes:
    """Frame bytes from the C encoder; InputError when the C code rejects the arguments."""
    m = _m()
    out = m.ffi.new("uint8_t[]", P.FRAME_MAX)
    n = m.lib.rm_frame_encode(kind, seq, payload, len(payload), out, P.FRAME_MAX)
    if n < 0:
        raise InputError(f"rm_frame_encode(kind=0x{kind:02x}, seq={seq}, {len(payload)} bytes) "
                         f"failed with {n}")
    return bytes(m.ffi.buffer(out, n))


def c_message_size(name: str, count: int = 0) -> int:
    return int(_m().lib.rm_msg_size(P.layout(name).id, count))


def c_is_routed(msg_id: int) -> bool:
    return bool(_m().lib.rm_msg_is_routed(msg_id))


def _fill(cstruct: Any, fields: tuple[P.Field, ...], values: dict[str, Any]) -> None:
    for f in fields:
        if f.count > 1:
            arr = getattr(cstruct, f.name)
            for i, v in enumerate(values[f.name]):
                arr[i] = v
        else:
            setattr(cstruct, f.name, values[f.name])


def _read(cstruct: Any, fields: tuple[P.Field, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields:
        v = getattr(cstruct, f.name)
        out[f.name] = [int(v[i]) for i in range(f.count)] if f.count > 1 else int(v)
    return out


def c_encode_message(name: str, fields: dict[str, Any] | None = None, **kw: Any) -> bytes:
    """Payload bytes produced by the generated C encoder from the generated C struct.

    Values are checked by the Python layout first (cffi would otherwise raise OverflowError
    without naming the field)."""
    P.encode_message(name, fields, **kw)  # validates names, ranges, counts
    lay = P.layout(name)
    values = {"hops": 0, **(fields or {}), **kw}
    m = _m()
    msg = m.ffi.new("rm_msg_t *")
    msg.id = lay.id
    body = getattr(msg.u, lay.name.lower())
    _fill(body, tuple(f for f in lay.all_fields
                      if not (lay.items and f.name == lay.items.count_field)), values)
    if lay.items is not None:
        items = list(values.get(lay.items.name, []))
        setattr(body, lay.items.count_field, len(items))
        arr = getattr(body, lay.items.name)
        for i, item in enumerate(items):
            _fill(arr[i], lay.items.fields, item)
    out = m.ffi.new("uint8_t[]", P.PAYLOAD_MAX)
    n = m.lib.rm_msg_encode(msg, out, P.PAYLOAD_MAX)
    if n < 0:
        raise InputError(f"rm_msg_encode({name}) failed with {n}")
    return bytes(m.ffi.buffer(out, n))


def c_decode_message(payload: bytes) -> P.Message:
    """Message decoded by the generated C decoder; InputError with the C error code."""
    m = _m()
    msg = m.ffi.new("rm_msg_t *")
    err = m.lib.rm_msg_decode(msg, payload, len(payload))
    if err != 0:
        raise InputError(f"rm_msg_decode failed with {err} on {bytes(payload).hex()}")
    lay = P.BY_ID[msg.id]
    body = getattr(msg.u, lay.name.lower())
    values = _read(body, lay.all_fields)
    if lay.items is not None:
        count = values.pop(lay.items.count_field)
        arr = getattr(body, lay.items.name)
        values[lay.items.name] = [_read(arr[i], lay.items.fields) for i in range(count)]
    return P.Message(lay.name, values)


class CFrameParser:
    """The firmware's streaming frame parser (``rm_frame_feed``) with FrameParser's API."""

    def __init__(self) -> None:
        m = _m()
        self._ffi, self._lib = m.ffi, m.lib
        self._p = self._ffi.new("rm_frame_parser_t *")
        self._lib.rm_frame_parser_init(self._p)
        self._flen = self._ffi.new("uint8_t *")

    @property
    def stats(self) -> dict[str, int]:
        p = self._p
        return {"frames": int(p.frames), "length_errors": int(p.length_errors),
                "sync_errors": int(p.sync_errors), "crc_errors": int(p.crc_errors)}

    def feed(self, data: bytes) -> list[bytes]:
        data = bytes(data)
        out: list[bytes] = []
        buf = self._ffi.from_buffer(data)
        used = 0
        while True:
            # the C length is a uint16: hand big inputs over in slices
            n = self._lib.rm_frame_feed(self._p, buf + used, min(len(data) - used, _SLICE),
                                        self._flen)
            used += n
            flen = self._flen[0]
            if flen:
                out.append(bytes(self._ffi.buffer(self._p.buf, flen)))
                continue
            if used >= len(data):
                return out


def c_decode_frames(data: bytes) -> list[bytes]:
    """Raw frames the C parser finds in ``data`` (a fresh parser)."""
    return CFrameParser().feed(data)


class CLink:
    """One firmware link port (``rm_link_t``); the bytes it writes collect in ``self.out``.

    ``writable`` limits what the fake UART accepts per call (to exercise short writes).
    """

    def __init__(self, port: int = 0, now_us: int = 0, writable: int | None = None) -> None:
        m = _m()
        self._ffi, self._lib = m.ffi, m.lib
        self.out = bytearray()
        self.writable = writable

        def uart_write(_ctx: Any, _port: int, data: Any, length: int) -> int:
            n = length if self.writable is None else min(length, self.writable)
            self.out += self._ffi.buffer(data, n)
            return n

        self._cb = self._ffi.callback(
            "int32_t(void *, uint8_t, const uint8_t *, uint16_t)", uart_write)
        self._hal = self._ffi.new("rm_hal_t *")
        self._hal.uart_write = self._cb
        self._link = self._ffi.new("rm_link_t *")
        err = self._lib.rm_link_init(self._link, self._hal, port, now_us)
        if err:
            raise InputError(f"rm_link_init failed with {err}")
        self._ppayload = self._ffi.new("const uint8_t **")

    @property
    def raw(self) -> Any:
        return self._link

    @property
    def stats(self) -> dict[str, int]:
        s = self._link.stats
        return {name: int(getattr(s, name)) for name in facts.LINK_STAT_FIELDS}

    @property
    def in_flight(self) -> int:
        return int(self._lib.rm_link_in_flight(self._link))

    @property
    def rto_us(self) -> int:
        return int(self._link.rto_us)

    def take_output(self) -> bytes:
        data = bytes(self.out)
        self.out.clear()
        return data

    def send(self, payload: bytes, now_us: int) -> int:
        """0, or the negative RM_ERR_* code (RM_ERR_FULL when the window is full)."""
        return int(self._lib.rm_link_send(self._link, payload, len(payload), now_us))

    def feed(self, data: bytes, now_us: int) -> list[bytes]:
        """Received bytes in; payloads delivered (in order) out."""
        data = bytes(data)
        buf = self._ffi.from_buffer(data)
        used = 0
        out: list[bytes] = []
        while True:
            used += self._lib.rm_link_rx(self._link, buf + used, min(len(data) - used, _SLICE),
                                         now_us)
            n = self._lib.rm_link_recv(self._link, self._ppayload)
            if n > 0:
                out.append(bytes(self._ffi.buffer(self._ppayload[0], n)))
            elif used >= len(data):
                return out

    def poll(self, now_us: int) -> None:
        self._lib.rm_link_poll(self._link, now_us)


# The names of the brief, for ``from robomat.firmware.codec import encode_frame`` (only the
# c_-prefixed names are re-exported by robomat.firmware, to keep them apart from
# robomat.protocol's pure-Python functions).
encode_frame = c_encode_frame
decode_frames = c_decode_frames
encode_message = c_encode_message
decode_message = c_decode_message
FrameParser = CFrameParser
