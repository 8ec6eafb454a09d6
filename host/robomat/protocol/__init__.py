"""The neighbour link protocol, host side: the spec model (:mod:`.spec`), the message codec
(:mod:`.codec`), framing and the streaming parser (:mod:`.framing`), the reliable link
(:mod:`.link`). This package re-exports each module's public names, so
``from robomat import protocol as proto; proto.encode_message(...)`` reads as before.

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

from .codec import (
    ERROR_UNMEASURED,
    Message,
    decode_message,
    encode_message,
    forwarded,
    ik_from_message,
    ik_goal_payload,
    ik_payload,
    is_routed,
    route_of,
)
from .framing import PARSER_COUNTERS, Frame, FrameParser, crc16, encode_frame
from .link import (
    LINK_COUNTERS,
    RTO_GRANULARITY_US,
    RTO_INIT_US,
    RTO_MAX_US,
    RTO_MIN_US,
    RX_BACKLOG_KEEP,
    RX_BACKLOG_MAX,
    ByteStream,
    Link,
)
from .spec import (
    ACK,
    BROADCAST,
    BY_ID,
    DATA,
    ENUMS,
    FORMATS,
    FRAME_MAX,
    FRAME_MIN,
    FRAME_OVERHEAD,
    HOST,
    KIND_NAMES,
    KINDS,
    LAYOUTS,
    MESSAGE_IDS,
    NAK,
    PAYLOAD_MAX,
    PROTOCOL_PATH,
    SEQ_MOD,
    SPEC,
    SYN,
    SYNC,
    SYNREQ,
    TX_BYTES,
    TYPES,
    VERSION,
    WINDOW,
    Field,
    ItemGroup,
    Layout,
    body_size,
    build_layouts,
    example,
    frame_size,
    from_fixed,
    layout,
    payload_size,
    to_fixed,
)

__all__ = [
    "PROTOCOL_PATH", "SPEC", "VERSION", "SYNC", "FRAME_MIN", "FRAME_MAX", "PAYLOAD_MAX", "WINDOW",
    "TX_BYTES", "FRAME_OVERHEAD", "SEQ_MOD", "KINDS", "DATA", "ACK", "NAK", "SYN", "SYNREQ",
    "KIND_NAMES", "BROADCAST", "HOST", "ENUMS", "TYPES", "FORMATS", "Field", "ItemGroup", "Layout",
    "build_layouts", "LAYOUTS", "BY_ID", "MESSAGE_IDS", "example", "layout", "payload_size",
    "body_size", "frame_size", "to_fixed", "from_fixed", "Message", "encode_message",
    "decode_message", "is_routed", "route_of", "forwarded", "ERROR_UNMEASURED", "ik_goal_payload",
    "ik_payload", "ik_from_message", "crc16", "encode_frame", "Frame", "PARSER_COUNTERS",
    "FrameParser", "RTO_MIN_US", "RTO_MAX_US", "RTO_INIT_US", "RTO_GRANULARITY_US",
    "RX_BACKLOG_MAX", "RX_BACKLOG_KEEP", "LINK_COUNTERS", "ByteStream", "Link",
]
