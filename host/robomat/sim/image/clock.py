"""The chip's cycle clock: ``uc_clock.c`` as a native block hook, or the same in Python.

The native hook is compiled once per source version with the host C compiler (``cc``,
which the project needs anyway for its cffi library) into ``build/image/``; without a
compiler the Python hook runs the same rules, several times slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import struct
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from unicorn import UC_HOOK_BLOCK, Uc, UcError
from unicorn.unicorn_py3 import unicorn as _ucmod

from ...paths import build_dir

__all__ = ["Clock", "Registers"]

_SRC = Path(__file__).with_name("uc_clock.c")
_E7FE = 0xE7FE


class _State(ctypes.Structure):
    _fields_ = [("cycles", ctypes.c_uint64), ("executed", ctypes.c_uint64),
                ("stop_cycles", ctypes.c_uint64), ("stopped", ctypes.c_uint32),
                ("spin", ctypes.c_uint32), ("emu_stop", ctypes.c_void_p),
                ("mem_read", ctypes.c_void_p)]


_lib: ctypes.CDLL | None | bool = None


def _native() -> ctypes.CDLL | None:
    global _lib
    if _lib is None:
        _lib = False
        if os.environ.get("ROBOMAT_IMAGE_PY_CLOCK") != "1":
            src = _SRC.read_bytes()
            out = build_dir() / "image" / f"uc_clock-{hashlib.sha256(src).hexdigest()[:12]}.so"
            cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
            try:
                if not out.exists() and cc:
                    out.parent.mkdir(parents=True, exist_ok=True)
                    tmp = out.with_suffix(f".{os.getpid()}.tmp")
                    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(tmp), str(_SRC)],
                                   check=True, capture_output=True)
                    tmp.replace(out)  # atomic: parallel test workers may race here
                if out.exists():
                    _lib = ctypes.CDLL(str(out))
            except (OSError, subprocess.CalledProcessError):
                _lib = False
    return _lib or None


class Clock:
    """Installs the block hook on ``uc``; ``cycles``, ``executed``, ``stop_cycles`` and the
    ``stopped`` / ``spin`` flags of the last run live in one C struct either way."""

    def __init__(self, uc: Uc) -> None:
        self.state = _State()
        self.uc = uc
        lib = _native()
        self.native = lib is not None
        if lib is not None:
            uclib = _ucmod.uclib
            self.state.emu_stop = ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value
            self.state.mem_read = ctypes.cast(uclib.uc_mem_read, ctypes.c_void_p).value
            self._fn = ctypes.cast(lib.rm_uc_clock_block, ctypes.c_void_p)
            self._handle = ctypes.c_size_t()
            status = uclib.uc_hook_add(uc._uch, ctypes.byref(self._handle), UC_HOOK_BLOCK,
                                       self._fn, ctypes.cast(ctypes.pointer(self.state),
                                                             ctypes.c_void_p), 1, 0)
            if status != 0:
                raise RuntimeError(f"uc_hook_add failed: {status}")
        else:
            uc.hook_add(UC_HOOK_BLOCK, self._block)

    def _block(self, uc: Uc, address: int, size: int, _: object) -> None:
        s = self.state
        if s.cycles >= s.stop_cycles:
            s.stopped = 1
            uc.emu_stop()
            return
        if size == 2 and int.from_bytes(uc.mem_read(address, 2), "little") == _E7FE:
            s.spin = 1
            s.stopped = 1
            uc.emu_stop()
            return
        s.cycles += size >> 1
        s.executed += size >> 1


class Registers:
    """Register access straight through libunicorn with preallocated buffers: the
    binding's ``reg_read`` / ``reg_write`` pick a ctypes class per call, which made the
    exception entry and return (a dozen registers each) the harness's largest cost."""

    def __init__(self, uc: Uc) -> None:
        self._h = uc._uch
        self._lib = _ucmod.uclib
        self._one = ctypes.c_uint32()
        self._one_ref = ctypes.byref(self._one)
        self._frame = (ctypes.c_char * 32)()
        self._half_buf = (ctypes.c_char * 2)()
        self._half = ctypes.c_uint16.from_buffer(self._half_buf)
        self._batches: dict[tuple[int, ...], tuple[Any, Any, Any, Any]] = {}

    def read(self, reg: int) -> int:
        self._lib.uc_reg_read(self._h, reg, self._one_ref)
        return self._one.value

    def mem_u16(self, address: int) -> int:
        """The half-word at ``address`` (0 where nothing is mapped)."""
        self._half.value = 0
        self._lib.uc_mem_read(self._h, address, self._half_buf, 2)
        return self._half.value

    def read_frame(self, address: int) -> tuple[int, ...]:
        """Eight words at ``address`` (an exception frame)."""
        status = self._lib.uc_mem_read(self._h, address, self._frame, 32)
        if status:
            raise UcError(status)
        return struct.unpack("<8I", self._frame)

    def write_frame(self, address: int, values: Sequence[int]) -> None:
        """Eight words to ``address`` (an exception frame)."""
        struct.pack_into("<8I", self._frame, 0, *values)
        status = self._lib.uc_mem_write(self._h, address, self._frame, 32)
        if status:
            raise UcError(status)

    def write(self, reg: int, value: int) -> None:
        self._one.value = value & 0xFFFFFFFF
        self._lib.uc_reg_write(self._h, reg, self._one_ref)

    def _batch(self, regs: tuple[int, ...]) -> tuple[Any, Any, Any, Any]:
        b = self._batches.get(regs)
        if b is None:
            n = len(regs)
            ids = (ctypes.c_int * n)(*regs)
            vals = (ctypes.c_uint32 * n)()
            ptrs = (ctypes.c_void_p * n)(*(ctypes.addressof(vals) + 4 * k for k in range(n)))
            b = self._batches[regs] = (ids, vals, ptrs, ctypes.c_int(n))
        return b

    def read_many(self, regs: tuple[int, ...]) -> list[int]:
        ids, vals, ptrs, n = self._batch(regs)
        self._lib.uc_reg_read_batch(self._h, ids, ptrs, n)
        return list(vals)

    def write_many(self, regs: tuple[int, ...], values: Sequence[int]) -> None:
        ids, vals, ptrs, n = self._batch(regs)
        for k, v in enumerate(values):
            vals[k] = v & 0xFFFFFFFF
        self._lib.uc_reg_write_batch(self._h, ids, ptrs, n)
