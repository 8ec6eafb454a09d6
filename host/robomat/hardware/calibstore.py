"""The persisted calibration record (firmware/core/rm_store.h) as the host sees it.

A node keeps its tables in two flash pages used alternately; the layout is declared once in
``shared/facts.json`` (``calib_store``, here as ``facts.STORE_*``). This module reads and
writes that layout in Python, for what the host does with it without a node:

* :func:`table_id` and :func:`calibration_date` are the id and date ``calib upload`` and
  ``robomat calibrate --upload`` write with the tables (the same file gives the same id on
  every node, so ``status`` shows which calibration a beam holds);
* :class:`CalibInfo` is a node's answer about its record (CALIB_INFO, ``Beam.calib_info``);
* :func:`newest` decodes a node's whole store (``robomat sim --flash-dir`` keeps one file
  per simulated node: the bytes of its two pages), :func:`encode_record` builds one page's
  record (tests craft pages with it; the firmware writes the same bytes, a test checks).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import facts
from .. import protocol as proto
from ..errors import InputError
from ..validate import check_output_dir
from .calibration import DIRECTIONS, Calibration

__all__ = ["CalibInfo", "StoredRecord", "calibration_date", "decode_page", "encode_record",
           "flash_dir_arg", "newest", "table_id", "FLASH_BYTES"]

FLASH_BYTES = facts.STORE_PAGES * facts.STORE_PAGE_BYTES
_SLOTS = 12  # RM_CALIB_MAX_POINTS: slots per direction
_HEADER = struct.Struct("<IIIIBB")  # magic, seq, id, date, counts


@dataclass(frozen=True)
class StoredRecord:
    """One valid record: which page, its sequence number, id, date (Unix seconds) and the
    tables as the firmware holds them (``(temp_c_q8, kappa_q10)`` integers per point)."""

    page: int
    seq: int
    id: int
    date: int
    tables_q: dict[str, list[tuple[int, int]]]

    def tables(self, direction: str) -> list[tuple[float, float]]:
        """``(temp_c, kappa_per_m)`` pairs of one direction, as CALIB_DATA carries them."""
        return [(t / 256.0, k / 1024.0) for t, k in self.tables_q[direction]]

    def date_utc(self) -> str:
        return _dt.datetime.fromtimestamp(self.date, _dt.UTC).isoformat(timespec="seconds")


@dataclass(frozen=True)
class CalibInfo:
    """Which calibration record a node's flash holds (CALIB_INFO): ``valid`` False when
    none (a fresh node, or only pages cut short or corrupt); ``id`` and ``date`` (Unix
    seconds UTC) are what the host wrote with it (robomat: robomat.hardware.calibstore)."""

    node: int
    valid: bool
    page: int
    seq: int
    id: int
    date: int
    positive: int
    negative: int

    @property
    def date_utc(self) -> str:
        return _dt.datetime.fromtimestamp(self.date, _dt.UTC).isoformat(
            timespec="seconds")

    @classmethod
    def from_message(cls, msg: proto.Message) -> CalibInfo:
        f = msg.fields
        return cls(f["node"], bool(f["valid"]), f["page"], f["seq"], f["id"], f["date"],
                   f["positive"], f["negative"])

    def to_dict(self) -> dict[str, Any]:
        if not self.valid:
            return {"valid": False}
        return {"valid": True, "page": self.page, "seq": self.seq, "id": f"{self.id:08x}",
                "date": self.date_utc, "points": {"positive": self.positive,
                                                  "negative": self.negative}}


def flash_dir_arg(text: str) -> Path:
    """argparse type of ``--flash-dir`` (robomat sim, robomat calibrate): a folder we may
    create files in."""
    try:
        return check_output_dir("", text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc).lstrip()) from None


def table_id(cal: Calibration) -> int:
    """CRC-32 of the tables as they go on the wire (Q8.8 temperatures, Q16.16 curvatures,
    in element order): the same tables give the same id, whatever the metadata."""
    data = json.dumps([[[(proto.to_fixed(t, "q8_8"), proto.to_fixed(k, "q16_16"))
                         for t, k in cal.table(i, d)] for d in DIRECTIONS]
                       for i in range(cal.n)], separators=(",", ":"))
    return zlib.crc32(data.encode())


def calibration_date(cal: Calibration, now: _dt.datetime | None = None) -> int:
    """The calibration's date in Unix seconds (UTC): its ``created_utc`` metadata (what
    ``robomat calibrate`` writes), else ``now`` (the upload's time)."""
    created = cal.metadata.get("created_utc")
    when = None
    if isinstance(created, str):
        try:
            when = _dt.datetime.fromisoformat(created)
        except ValueError:
            when = None
    if when is None:
        when = now or _dt.datetime.now(_dt.UTC)
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return max(0, min(int(when.timestamp()), 0xFFFFFFFF))


def encode_record(seq: int, table: int, date: int,
                  tables_q: dict[str, list[tuple[int, int]]]) -> bytes:
    """The RM_STORE_RECORD_BYTES of one record (unused slots erased, 0xFF), CRC included."""
    counts = [len(tables_q.get(d, [])) for d in DIRECTIONS]
    body = bytearray(_HEADER.pack(facts.STORE_MAGIC, seq, table, date, *counts))
    for d in DIRECTIONS:
        points = tables_q.get(d, [])
        for i in range(_SLOTS):
            body += struct.pack("<hh", *points[i]) if i < len(points) else b"\xff" * 4
    assert len(body) == facts.STORE_CRC_AT
    return bytes(body) + struct.pack("<H", proto.crc16(body))


def decode_page(page: bytes, index: int) -> StoredRecord | None:
    """The record of one page if it is valid (magic, counts and CRC), else None."""
    if len(page) < facts.STORE_RECORD_BYTES:
        return None
    magic, seq, table, date, n_pos, n_neg = _HEADER.unpack_from(page)
    counts = (n_pos, n_neg)
    if magic != facts.STORE_MAGIC or any(c == 1 or c > _SLOTS for c in counts):
        return None
    (crc,) = struct.unpack_from("<H", page, facts.STORE_CRC_AT)
    if crc != proto.crc16(page[:facts.STORE_CRC_AT]):
        return None
    tables: dict[str, list[tuple[int, int]]] = {}
    for di, d in enumerate(DIRECTIONS):
        at = facts.STORE_POINTS_AT + di * _SLOTS * facts.STORE_POINT_BYTES
        tables[d] = [struct.unpack_from("<hh", page, at + 4 * i) for i in range(counts[di])]
    return StoredRecord(index, seq, table, date, tables)


def newest(flash: bytes) -> StoredRecord | None:
    """The newest valid record of a node's store (both pages), as rm_store_find picks it."""
    size = facts.STORE_PAGE_BYTES
    records = [decode_page(flash[i * size:(i + 1) * size], i) for i in range(facts.STORE_PAGES)]
    valid = [r for r in records if r is not None]
    if len(valid) == 2:
        a, b = valid
        # newer by wrapping difference, as the firmware compares them
        diff = (b.seq - a.seq) & 0xFFFFFFFF
        return b if 0 < diff < 1 << 31 else a
    return valid[0] if valid else None


def to_json(record: StoredRecord | None) -> dict[str, Any]:
    if record is None:
        return {"valid": False}
    return {"valid": True, "page": record.page, "seq": record.seq, "id": f"{record.id:08x}",
            "date": record.date_utc(),
            "points": {d: len(record.tables_q[d]) for d in DIRECTIONS}}
