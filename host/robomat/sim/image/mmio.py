"""The base of every peripheral model: registers by the SVD, byte and half-word accesses
merged into the 32-bit register, ``read_<REG>`` / ``write_<REG>`` dispatch, and the error an
unimplemented register raises (see ``peripherals.py`` for how to add a model)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from . import svd

if TYPE_CHECKING:
    from .mcu import Mcu

__all__ = ["ImageError", "UnimplementedRegister", "Peripheral"]


class ImageError(RuntimeError):
    """The emulated chip did something the models cannot follow."""


class UnimplementedRegister(ImageError):
    """The image touched a register (or address) no model implements."""


class Peripheral:
    SVD_NAME = ""
    IMPLEMENTED: frozenset[str] = frozenset()
    SIZE = 0x400

    def __init__(self, mcu: Mcu, svd_name: str | None = None) -> None:
        self.mcu = mcu
        self._fields: dict[tuple[str, str], svd.Field] = {}
        # word offset -> (register, read_/write_ method or None), filled on first access
        self._rd: dict[int, tuple[str, Callable[[], int] | None]] = {}
        self._wr: dict[int, tuple[str, Callable[[int], None] | None]] = {}
        self.svd = svd.load()[svd_name or self.SVD_NAME]
        self.name = self.svd.name
        self.base = self.svd.base
        self.by_offset: dict[int, str] = {}
        for reg in self.svd.registers.values():
            # CCMR1_Output / CCMR1_Input share an offset: the header's name is the prefix
            self.by_offset.setdefault(reg.offset, reg.name.split("_Output")[0]
                                      .split("_Input")[0])
        self.regs: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.regs = {}
        for reg in self.svd.registers.values():
            self.regs.setdefault(self.by_offset[reg.offset], reg.reset_value)

    def svd_reset(self, name: str) -> int:
        """The SVD's reset value of register ``name`` (0 if the SVD has none)."""
        for reg in self.svd.registers.values():
            if self.by_offset[reg.offset] == name:
                return reg.reset_value
        return 0

    def field(self, reg: str, name: str) -> svd.Field:
        key = (reg, name)
        f = self._fields.get(key)
        if f is None:
            f = self._fields[key] = self._find_field(reg, name)
        return f

    def _find_field(self, reg: str, name: str) -> svd.Field:
        for r in self.svd.registers.values():
            if r.name.startswith(reg) and name in r.fields:
                return r.fields[name]
        raise KeyError(f"{self.name}.{reg}.{name}")

    def bit(self, reg: str, name: str) -> int:
        return self.field(reg, name).mask

    def _reg(self, offset: int, write: bool) -> str:
        name = self.by_offset.get(offset & ~3)
        if name is None or name not in self.IMPLEMENTED:
            what = f"{self.name}.{name}" if name else f"{self.name}+{offset:#x}"
            raise UnimplementedRegister(
                f"{'write to' if write else 'read of'} {what} ({self.base + offset:#010x}): "
                f"not implemented by the {type(self).__name__} model")
        return name

    def read(self, offset: int, size: int) -> int:
        d = self._rd.get(offset & ~3)
        if d is None:
            name = self._reg(offset, False)
            d = self._rd[offset & ~3] = (name, getattr(self, "read_" + name, None))
        name, fn = d
        value = fn() if fn is not None else self.regs[name]
        if size == 4 and not offset & 3:
            return value & 0xFFFFFFFF
        shift = 8 * (offset & 3)
        return (value >> shift) & ((1 << (8 * size)) - 1)

    def write(self, offset: int, size: int, value: int) -> None:
        d = self._wr.get(offset & ~3)
        if d is None:
            name = self._reg(offset, True)
            d = self._wr[offset & ~3] = (name, getattr(self, "write_" + name, None))
        name, fn = d
        if size < 4:  # a narrow store replaces its bytes of the register
            shift = 8 * (offset & 3)
            mask = ((1 << (8 * size)) - 1) << shift
            value = (self.regs[name] & ~mask) | ((value << shift) & mask)
        if fn is not None:
            fn(value & 0xFFFFFFFF)
        else:
            self.regs[name] = value & 0xFFFFFFFF

    def irq_line(self) -> bool:
        return False
