"""The firmware image as the emulator needs it: loadable segments, symbols, struct layouts.

pyelftools rather than ``struct`` on the program headers: the segments alone would take 30
lines, but the harness also reads the image's own DWARF (``make firmware`` builds with -g)
for where ``rm_node_t``'s fields sit in the M0's RAM, so the chain reads a node's committed
curvature or link counters the way a debugger over SWD would, without a second copy of the
struct layout (the host library's layout differs: 64-bit pointers).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from elftools.elf.elffile import ELFFile

__all__ = ["APP_BASE", "FLASH_BASE", "Image", "Member", "load_image", "with_image_crc"]

FLASH_BASE = 0x08000000
APP_BASE = 0x08001000  # behind the chain bootloader's 4 KiB (docs/board.md, "Flash map")


@dataclass(frozen=True)
class Member:
    """A field of a struct in the image: byte offset, size, signedness, element count."""

    offset: int
    size: int
    signed: bool
    count: int = 1          # > 1 for an array of scalars


@dataclass
class Image:
    path: Path
    segments: list[tuple[int, bytes]]         # (load address, bytes) of every PT_LOAD
    symbols: dict[str, tuple[int, int]]       # name -> (address, size)
    entry: int
    _dwarf: Any = None

    def symbol(self, name: str) -> int:
        if name not in self.symbols:
            raise KeyError(f"{self.path.name}: no symbol {name!r}")
        return self.symbols[name][0]

    def flash_bytes(self, base: int, size: int) -> bytes:
        """The flash contents from the segments (erased flash reads 0xFF)."""
        out = bytearray(b"\xff" * size)
        for addr, data in self.segments:
            if base <= addr < base + size:
                out[addr - base:addr - base + len(data)] = data
        return bytes(out)

    @functools.cached_property
    def build_id(self) -> int:
        """RM_FW_BUILD_ID from the application's version record (magic, version, build id)
        at 0x080010C0, behind the chain bootloader (0x080000C0 in an image without one)."""
        flash = self.flash_bytes(FLASH_BASE, APP_BASE - FLASH_BASE + 0x100)
        for base in (APP_BASE, FLASH_BASE):
            rec = flash[base - FLASH_BASE + 0xC0:base - FLASH_BASE + 0xD0]
            if rec[:4] == b"RMFW":
                return int.from_bytes(rec[8:12], "little")
        return 0

    def with_bootloader(self, boot: Image) -> Image:
        """This application and the chain bootloader ``boot`` in one flash, as ``make
        flash`` writes them: the application's symbols and DWARF (the chain reads its node
        state), the bootloader's symbols under ``boot.``."""
        symbols = dict(self.symbols)
        symbols.update({f"boot.{k}": v for k, v in boot.symbols.items()})
        return Image(self.path, boot.segments + self.segments, symbols, boot.entry,
                     self._dwarf)

    def layout(self, type_name: str) -> dict[tuple[Any, ...], Member]:
        """Every scalar field of a typedef'd struct, by path: ``("kappa_q16",)``,
        ``("link", 1, "stats", "tx_frames")``; arrays of structs are indexed."""
        return _layout(self, type_name)


def with_image_crc(elf_bytes: bytes) -> bytes:
    """An application ELF (bytes) with its ``.rm_crc`` word recomputed over its loadable
    bytes, as tools/image_crc.py does after the link: a test that patches the image's code
    keeps the chain bootloader starting it."""
    import io

    from ...protocol import crc16

    f = ELFFile(io.BytesIO(elf_bytes))
    sec = f.get_section_by_name(".rm_crc")
    end = sec["sh_addr"]
    segs = [(g["p_paddr"], g.data()) for g in f.iter_segments()
            if g["p_type"] == "PT_LOAD" and g["p_filesz"] > 0]
    image = bytearray(b"\xff" * (end - APP_BASE))
    for addr, data in segs:
        if APP_BASE <= addr < end:
            chunk = data[:end - addr]
            image[addr - APP_BASE:addr - APP_BASE + len(chunk)] = chunk
    out = bytearray(elf_bytes)
    off = sec["sh_offset"]
    out[off:off + 4] = crc16(bytes(image)).to_bytes(4, "little")
    return bytes(out)


def load_image(path: Path | str) -> Image:
    path = Path(path)
    with path.open("rb") as fh:
        elf = ELFFile(fh)
        if elf["e_machine"] != "EM_ARM" or elf.elfclass != 32:
            raise ValueError(f"{path}: not a 32-bit ARM ELF")
        segments = [(seg["p_paddr"], seg.data()) for seg in elf.iter_segments()
                    if seg["p_type"] == "PT_LOAD" and seg["p_filesz"] > 0]
        symbols: dict[str, tuple[int, int]] = {}
        symtab = elf.get_section_by_name(".symtab")
        for sym in symtab.iter_symbols() if symtab is not None else []:
            if sym.name:
                symbols.setdefault(sym.name, (sym["st_value"], sym["st_size"]))
        dwarf = _read_dwarf(elf) if elf.has_dwarf_info() else None
        return Image(path, segments, symbols, elf["e_entry"], dwarf)


def _read_dwarf(elf: ELFFile) -> dict[str, Any]:
    """The DIEs of named typedefs and structs, as plain dicts (the file may close)."""
    types: dict[int, dict[str, Any]] = {}
    typedefs: dict[str, int] = {}
    for cu in elf.get_dwarf_info().iter_CUs():
        for die in cu.iter_DIEs():
            if die.tag not in ("DW_TAG_typedef", "DW_TAG_structure_type", "DW_TAG_member",
                               "DW_TAG_array_type", "DW_TAG_subrange_type",
                               "DW_TAG_base_type", "DW_TAG_volatile_type",
                               "DW_TAG_const_type", "DW_TAG_enumeration_type",
                               "DW_TAG_pointer_type"):
                continue
            a = die.attributes
            entry: dict[str, Any] = {"tag": die.tag}
            if "DW_AT_name" in a:
                entry["name"] = a["DW_AT_name"].value.decode()
            if "DW_AT_type" in a:
                entry["type"] = a["DW_AT_type"].value + cu.cu_offset
            if "DW_AT_byte_size" in a:
                entry["size"] = a["DW_AT_byte_size"].value
            if "DW_AT_encoding" in a:
                entry["encoding"] = a["DW_AT_encoding"].value
            if "DW_AT_data_member_location" in a:
                entry["offset"] = a["DW_AT_data_member_location"].value
            if "DW_AT_upper_bound" in a:
                entry["upper"] = a["DW_AT_upper_bound"].value
            if die.tag in ("DW_TAG_structure_type", "DW_TAG_array_type"):
                entry["children"] = [c.offset for c in die.iter_children()]
            types[die.offset] = entry
            if die.tag == "DW_TAG_typedef" and "name" in entry:
                typedefs.setdefault(entry["name"], die.offset)
    return {"types": types, "typedefs": typedefs}


def _layout(image: Image, type_name: str) -> dict[tuple[Any, ...], Member]:
    if image._dwarf is None:
        raise ValueError(f"{image.path}: no DWARF (build with -g)")
    types = image._dwarf["types"]
    out: dict[tuple[Any, ...], Member] = {}

    def strip(off: int) -> dict[str, Any]:
        t = types[off]
        while t["tag"] in ("DW_TAG_typedef", "DW_TAG_volatile_type", "DW_TAG_const_type"):
            t = types[t["type"]]
        return t

    def size_of(t: dict[str, Any]) -> int:
        if "size" in t:
            return int(t["size"])
        if t["tag"] == "DW_TAG_array_type":
            return size_of(strip(t["type"])) * _count(t)
        raise ValueError(f"no size for {t}")

    def _count(t: dict[str, Any]) -> int:
        n = 1
        for c in t["children"]:
            n *= int(types[c].get("upper", 0)) + 1
        return n

    def walk(t: dict[str, Any], base: int, path: tuple[Any, ...]) -> None:
        if t["tag"] == "DW_TAG_structure_type":
            for c in t["children"]:
                m = types.get(c)
                if m is None or m["tag"] != "DW_TAG_member":
                    continue
                walk(strip(m["type"]), base + int(m.get("offset", 0)), path + (m["name"],))
        elif t["tag"] == "DW_TAG_array_type":
            elem = strip(t["type"])
            n = _count(t)
            if elem["tag"] == "DW_TAG_structure_type":
                step = size_of(elem)
                for k in range(n):
                    walk(elem, base + k * step, path + (k,))
            else:
                out[path] = Member(base, size_of(elem), elem.get("encoding") == 5, n)
        else:  # base, enum or pointer type: a scalar (DW_ATE_signed = 5)
            out[path] = Member(base, size_of(t), t.get("encoding") == 5)

    off = image._dwarf["typedefs"].get(type_name)
    if off is None:
        raise KeyError(f"{image.path.name}: no type {type_name!r} in its DWARF")
    walk(strip(off), 0, ())
    return out
