"""The chip's cycle clock and, natively, its whole wake (``uc_clock.c``), or the clock in Python.

The native code is compiled once per source version with the host C compiler (``cc``,
which the project needs anyway for its cffi library) into ``build/image/``. With it,
:class:`NativeChip` holds the run loop, the NVIC, SysTick, TIM2/TIM3, IWDG and the event
queue in one C struct (``mcu.py`` calls into it); without a compiler :class:`Clock` is the
block hook in Python and ``mcu.py`` runs the same rules in Python, many times slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import struct
import subprocess
import weakref
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from unicorn import UC_HOOK_BLOCK, Uc, UcError
from unicorn.unicorn_py3 import unicorn as _ucmod

from ...paths import build_dir

__all__ = ["Clock", "NativeChip", "Registers", "native_available"]

# the native wake: uc_clock.c (clock, queue, run loop), uc_nvic.c, uc_periph.c, uc_chip.h
_SRCS = tuple(Path(__file__).with_name(f"uc_{part}.c") for part in ("clock", "nvic", "periph"))
_HEADER = Path(__file__).with_name("uc_chip.h")
# uc_clock.c's RUN_* results of a run and ERR_* kinds (info[0] with RUN_ERROR)
RUN_PY_EVENT, RUN_RESET, RUN_ERROR, RUN_HARDFAULT, RUN_LOCKUP = 1, 2, 3, 4, 5
ERR_PYTHON, ERR_UNIMPLEMENTED, ERR_RETURN_THREAD, ERR_RETURN_PSP, ERR_FRAME = 1, 2, 3, 4, 5
ERR_VECTOR = 7
_E7FE = 0xE7FE


class _Chip(ctypes.Structure):
    """The prefix of uc_chip.h's rm_chip_t that Python reads and writes (same order)."""

    _fields_ = [("cycles", ctypes.c_uint64), ("executed", ctypes.c_uint64),
                ("stop_cycles", ctypes.c_uint64), ("stopped", ctypes.c_uint32),
                ("spin", ctypes.c_uint32), ("emu_stop", ctypes.c_void_p),
                ("mem_read", ctypes.c_void_p), ("run_limit", ctypes.c_uint64),
                ("exceptions_taken", ctypes.c_uint64), ("runs", ctypes.c_uint64),
                ("py_seq", ctypes.c_uint64), ("seq", ctypes.c_uint64),
                ("sleeping", ctypes.c_uint32), ("busy_waiting", ctypes.c_uint32),
                ("idle", ctypes.c_uint32), ("halted", ctypes.c_uint32),
                ("reset_request", ctypes.c_uint32), ("error", ctypes.c_uint32),
                ("py_lines", ctypes.c_uint32), ("nactive", ctypes.c_uint32),
                ("active", ctypes.c_uint32 * 16), ("info", ctypes.c_uint32 * 4),
                ("vector_base", ctypes.c_uint32), ("nev", ctypes.c_uint32)]


class _Cfg(ctypes.Structure):
    """uc_clock.c's rm_chip_cfg_t."""

    _fields_ = [("uc", ctypes.c_void_p), ("emu_start", ctypes.c_void_p),
                ("emu_stop", ctypes.c_void_p), ("mem_read", ctypes.c_void_p),
                ("mem_write", ctypes.c_void_p), ("reg_read", ctypes.c_void_p),
                ("reg_write", ctypes.c_void_p), ("hook_add", ctypes.c_void_p),
                ("mmio_map", ctypes.c_void_p), ("regid", ctypes.c_int * 10),
                ("err_exception", ctypes.c_int), ("hook_intr", ctypes.c_int),
                ("hook_block", ctypes.c_int), ("irq", ctypes.c_uint32 * 2),
                ("tim_index", (ctypes.c_int8 * 256) * 2),
                ("tim_reset", (ctypes.c_uint32 * 16) * 2),
                ("tim_width", ctypes.c_uint32 * 2), ("tim_cen", ctypes.c_uint32),
                ("tim_ug", ctypes.c_uint32), ("tim_cc1ie", ctypes.c_uint32),
                ("tim_cc1if", ctypes.c_uint32), ("iwdg_index", ctypes.c_int8 * 256),
                ("iwdg_reset", ctypes.c_uint32 * 5), ("apb_base", ctypes.c_uint32),
                ("iwdg_base", ctypes.c_uint32), ("scs_base", ctypes.c_uint32),
                ("flash_host", ctypes.c_void_p), ("sram_host", ctypes.c_void_p)]


# uc_clock.c's register orders (T_*, W_*)
TIMER_REGS = ("CR1", "CR2", "SMCR", "DIER", "SR", "EGR", "CCMR1", "CCMR2", "CCER", "CNT",
              "PSC", "ARR", "CCR1", "CCR2", "CCR3", "CCR4")
IWDG_REGS = ("KR", "PR", "RLR", "SR", "WINR")

_lib: ctypes.CDLL | None | bool = None


def _native() -> ctypes.CDLL | None:
    global _lib
    if _lib is None:
        _lib = False
        if os.environ.get("ROBOMAT_IMAGE_PY_CLOCK") != "1":
            src = b"".join(p.read_bytes() for p in (*_SRCS, _HEADER))
            out = build_dir() / "image" / f"uc_clock-{hashlib.sha256(src).hexdigest()[:12]}.so"
            cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
            try:
                if not out.exists() and cc:
                    out.parent.mkdir(parents=True, exist_ok=True)
                    tmp = out.with_suffix(f".{os.getpid()}.tmp")
                    subprocess.run([cc, "-O2", "-std=c99", "-shared", "-fPIC", "-o",
                                    str(tmp), *map(str, _SRCS)], check=True,
                                   capture_output=True)
                    tmp.replace(out)  # atomic: parallel test workers may race here
                if out.exists():
                    lib = ctypes.CDLL(str(out))
                    lib.rm_run_until.argtypes = [ctypes.c_void_p, ctypes.c_uint64]
                    lib.rm_run_until.restype = ctypes.c_int
                    lib.rm_push.argtypes = [ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint32,
                                            ctypes.c_uint32]
                    lib.rm_push.restype = ctypes.c_uint64
                    lib.rm_next_event.argtypes = [ctypes.c_void_p]
                    lib.rm_next_event.restype = ctypes.c_uint64
                    lib.rm_enter.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
                    lib.rm_icsr.argtypes = [ctypes.c_void_p]
                    lib.rm_icsr.restype = ctypes.c_uint32
                    lib.rm_tim_get.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
                    lib.rm_tim_get.restype = ctypes.c_uint32
                    lib.rm_iwdg_get.argtypes = [ctypes.c_void_p, ctypes.c_int]
                    lib.rm_iwdg_get.restype = ctypes.c_uint32
                    lib.rm_advance.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int,
                                               ctypes.c_int, ctypes.c_uint64,
                                               ctypes.POINTER(ctypes.c_int)]
                    lib.rm_advance.restype = ctypes.c_int
                    lib.rm_earliest_awake.argtypes = [ctypes.c_void_p, ctypes.c_void_p,
                                                      ctypes.c_int, ctypes.c_uint64]
                    lib.rm_earliest_awake.restype = ctypes.c_uint64
                    for fn in (lib.rm_chip_reset, lib.rm_core_reset):
                        fn.argtypes = [ctypes.c_void_p]
                        fn.restype = None
                    lib.rm_chip_free.argtypes = [ctypes.c_char_p]
                    lib.rm_chip_free.restype = None
                    if lib.rm_chip_size() >= ctypes.sizeof(_Chip) and \
                            lib.rm_chip_cfg_size() == ctypes.sizeof(_Cfg):
                        _lib = lib
            except (OSError, subprocess.CalledProcessError):
                _lib = False
    return _lib or None


def native_available() -> bool:
    """Whether the native wake (uc_clock.c) is compiled and loaded."""
    return _native() is not None


def native_lib() -> ctypes.CDLL:
    lib = _native()
    if lib is None:
        raise RuntimeError("the native image engine is not available")
    return lib


class NativeChip:
    """One chip's rm_chip_t: ``state`` is its Python-visible prefix (:class:`_Chip`), ``ref``
    the pointer the C functions take. ``tables`` gives the SVD's register layout of the
    native models: {"TIM2": (index by word offset, reset values, width mask), "TIM3": ...,
    "IWDG": (index, reset values)}, the timers' CEN/UG/CC1IE/CC1IF masks, IRQ numbers,
    and the base addresses."""

    native = True

    def __init__(self, uc: Uc, regids: Sequence[int], tables: dict[str, Any]) -> None:
        lib = native_lib()
        self.lib = lib
        self._buf = ctypes.create_string_buffer(lib.rm_chip_size())
        self.state = _Chip.from_buffer(self._buf)
        self.ref = ctypes.addressof(self._buf)
        uclib = _ucmod.uclib
        cfg = _Cfg()
        cfg.uc = uc._uch.value if hasattr(uc._uch, "value") else uc._uch
        for name in ("emu_start", "emu_stop", "mem_read", "mem_write", "reg_read",
                     "reg_write", "hook_add", "mmio_map"):
            setattr(cfg, name, ctypes.cast(getattr(uclib, "uc_" + name), ctypes.c_void_p).value)
        for k, r in enumerate(regids):
            cfg.regid[k] = r
        from unicorn import UC_ERR_EXCEPTION, UC_HOOK_INTR
        cfg.err_exception = UC_ERR_EXCEPTION
        cfg.hook_intr = UC_HOOK_INTR
        cfg.hook_block = UC_HOOK_BLOCK
        for k, name in enumerate(("TIM2", "TIM3")):
            index, reset, width = tables[name]
            for off in range(256):
                cfg.tim_index[k][off] = index.get(off, -1)
            for r, v in enumerate(reset):
                cfg.tim_reset[k][r] = v
            cfg.tim_width[k] = width
            cfg.irq[k] = tables["irq"][name]
        cfg.tim_cen, cfg.tim_ug, cfg.tim_cc1ie, cfg.tim_cc1if = tables["timer_masks"]
        index, reset = tables["IWDG"]
        for off in range(256):
            cfg.iwdg_index[off] = index.get(off, -1)
        for r, v in enumerate(reset):
            cfg.iwdg_reset[r] = v
        cfg.apb_base, cfg.iwdg_base, cfg.scs_base = tables["bases"]
        cfg.flash_host, cfg.sram_host = tables["host_memory"]
        status = lib.rm_chip_init(ctypes.c_void_p(self.ref), ctypes.byref(cfg))
        # the queue is malloc'ed by the C side: freed with the chip (after Unicorn's handle
        # is closed no hook can touch it any more)
        self._finalizer = weakref.finalize(self, lib.rm_chip_free, self._buf)
        if status != 0:
            raise UcError(status)


class Clock:
    """The Python wake's block hook on ``uc`` (uc_clock.c's chip_block in Python):
    ``cycles``, ``executed``, ``stop_cycles`` and the ``stopped`` / ``spin`` flags of the
    last run, with the chip's other flags, live in one :class:`_Chip` struct as in C."""

    native = False

    def __init__(self, uc: Uc) -> None:
        self.state = _Chip()
        self.uc = uc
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
