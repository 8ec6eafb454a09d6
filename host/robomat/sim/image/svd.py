"""ST's register map (CMSIS-SVD) of the STM32F0x2 family, parsed with the standard library.

``shared/svd/stm32f0x2.svd`` is the only source of the image engine's register addresses,
reset values and field positions; nothing here types the map again. The SVD is plain XML
with three features this parser resolves: ``derivedFrom`` peripherals (USART2 is USART1 at
another base), ``dim`` register arrays (``CCR%s`` with ``dimIndex`` 1,2,3,4) and numbers
written in hex or decimal. ``xml.etree`` does this in about 50 lines and 0.2 s; the
``cmsis-svd`` package would add a dependency for the same three rules.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from ...paths import SHARED

__all__ = ["SVD_PATH", "Field", "Register", "Peripheral", "Device", "load"]

SVD_PATH = SHARED / "svd" / "stm32f0x2.svd"


def _int(text: str | None, default: int = 0) -> int:
    if text is None:
        return default
    t = text.strip().lower()
    if t.startswith("#"):
        return int(t[1:].replace("x", "0"), 2)
    return int(t, 0)


@dataclass(frozen=True)
class Field:
    name: str
    bit_offset: int
    bit_width: int

    @property
    def mask(self) -> int:
        return ((1 << self.bit_width) - 1) << self.bit_offset


@dataclass(frozen=True)
class Register:
    name: str
    offset: int          # bytes from the peripheral's base
    size_bits: int
    reset_value: int
    fields: dict[str, Field]


@dataclass
class Peripheral:
    name: str
    base: int
    registers: dict[str, Register] = field(default_factory=dict)
    interrupts: dict[str, int] = field(default_factory=dict)

    def address(self, register: str) -> int:
        return self.base + self.registers[register].offset

    def register_at(self, offset: int) -> Register | None:
        for r in self.registers.values():
            if r.offset == offset:
                return r
        return None


@dataclass
class Device:
    name: str
    peripherals: dict[str, Peripheral]

    def __getitem__(self, name: str) -> Peripheral:
        return self.peripherals[name]

    def interrupt(self, name: str) -> int:
        """IRQ number of an interrupt by its SVD name (``USART1``, ``TIM2``)."""
        for p in self.peripherals.values():
            if name in p.interrupts:
                return p.interrupts[name]
        raise KeyError(name)


def _registers(node: ET.Element, defaults: tuple[int, int]) -> dict[str, Register]:
    out: dict[str, Register] = {}
    regs = node.find("registers")
    if regs is None:
        return out
    for r in regs.iter("register"):
        size = _int(r.findtext("size"), defaults[0])
        reset = _int(r.findtext("resetValue"), defaults[1])
        fields: dict[str, Field] = {}
        fs = r.find("fields")
        for f in (fs.findall("field") if fs is not None else []):
            if f.find("bitOffset") is not None:
                lsb, width = _int(f.findtext("bitOffset")), _int(f.findtext("bitWidth"), 1)
            elif f.find("lsb") is not None:
                lsb = _int(f.findtext("lsb"))
                width = _int(f.findtext("msb")) - lsb + 1
            else:  # bitRange "[msb:lsb]"
                msb_s, lsb_s = f.findtext("bitRange", "[0:0]").strip("[]").split(":")
                lsb, width = int(lsb_s), int(msb_s) - int(lsb_s) + 1
            fields[f.findtext("name", "").strip()] = Field(f.findtext("name", "").strip(),
                                                           lsb, width)
        name = r.findtext("name", "").strip()
        offset = _int(r.findtext("addressOffset"))
        dim = r.findtext("dim")
        if dim is None:
            out[name] = Register(name, offset, size, reset, fields)
            continue
        step = _int(r.findtext("dimIncrement"))
        index_text = r.findtext("dimIndex")
        count = _int(dim)
        if index_text is None:
            indices = [str(i) for i in range(count)]
        elif "-" in index_text and "," not in index_text:
            a, b = index_text.split("-")
            indices = [str(i) for i in range(int(a), int(b) + 1)]
        else:
            indices = [s.strip() for s in index_text.split(",")]
        for k, idx in enumerate(indices[:count]):
            n = name.replace("%s", idx)
            out[n] = Register(n, offset + k * step, size, reset, fields)
    return out


@functools.lru_cache(maxsize=4)
def load(path: Path | str = SVD_PATH) -> Device:
    """The device of an SVD file (cached: the models of every emulated chip share it)."""
    root = ET.parse(str(path)).getroot()
    defaults = (_int(root.findtext("size"), 32), _int(root.findtext("resetValue"), 0))
    nodes = {p.findtext("name", "").strip(): p
             for p in root.find("peripherals").findall("peripheral")}  # type: ignore[union-attr]
    out: dict[str, Peripheral] = {}
    for name, p in nodes.items():
        base = _int(p.findtext("baseAddress"))
        src = p
        if p.get("derivedFrom"):
            src = nodes[p.get("derivedFrom", "")]
        regs = _registers(src, defaults)
        if p.find("registers") is not None and src is not p:
            regs.update(_registers(p, defaults))
        irqs = {i.findtext("name", "").strip(): _int(i.findtext("value"))
                for i in p.findall("interrupt")}
        out[name] = Peripheral(name, base, regs, irqs)
    return Device(root.findtext("name", "").strip(), out)
