"""One emulated STM32F042F6P6: Unicorn's Cortex-M0 (Thumb, M-class) and ST's peripherals.

Memory: 32 KiB flash at 0x08000000 (from the ELF's PT_LOAD segments; stores only through
the flash interface's PG), 6 KiB SRAM at 0x20000000, the peripherals through ``mmio_map``
(a read hook on plain memory cannot change what the CPU reads). Unicorn has no NVIC, so
this class is it (in C, ``uc_clock.c``, when a compiler is found; these Python methods
are the same rules and the fallback): between runs it takes the highest-priority
pending, enabled exception (PRIMASK and the active exception's priority permitting),
pushes the 8-word frame, sets
IPSR and LR = EXC_RETURN and jumps to the vector; a branch to EXC_RETURN raises QEMU's
exception exit (UC_HOOK_INTR 8) at pc 0xfffffff8 / 0xfffffff0, where ``_intr`` pops the
frame and the run goes on when nothing else needs the harness (without the hook Unicorn
would stop with UC_ERR_EXCEPTION there).

Cycle model (deterministic, from executed instructions only): one cycle per 16-bit
half-word of code executed (a 16-bit instruction 1, BL 2), charged when a translation
block starts; 16 cycles per exception entry and per return (the M0's figures); no flash
wait states, no bus stalls. A run stops at the first block boundary at or after the next
peripheral event (a byte, a compare match, SysTick, the watchdog), so events are handled
within one block of their time. WFI stops the run (Unicorn does); the chip then sleeps
and its clock jumps to the next event, which is why the firmware's main loop sleeps.
"""

from __future__ import annotations

import ctypes
import heapq
import struct
from collections.abc import Callable

from unicorn import (
    UC_ARCH_ARM,
    UC_ERR_EXCEPTION,
    UC_HOOK_INTR,
    UC_HOOK_MEM_WRITE,
    UC_MODE_MCLASS,
    UC_MODE_THUMB,
    UC_PROT_ALL,
    Uc,
    UcError,
)
from unicorn import arm_const as A

from . import clock as clk_mod
from . import peripherals as per
from . import svd
from .clock import ERR_FRAME as _ERR_FRAME
from .clock import ERR_PYTHON as _ERR_PYTHON
from .clock import ERR_RETURN_PSP as _ERR_RETURN_PSP
from .clock import ERR_RETURN_THREAD as _ERR_RETURN_THREAD
from .clock import ERR_UNIMPLEMENTED as _ERR_UNIMPLEMENTED
from .clock import ERR_VECTOR as _ERR_VECTOR
from .clock import RUN_ERROR as _RUN_ERROR
from .clock import RUN_HARDFAULT as _RUN_HARDFAULT
from .clock import RUN_LOCKUP as _RUN_LOCKUP
from .clock import RUN_PY_EVENT as _RUN_PY_EVENT
from .clock import RUN_RESET as _RUN_RESET
from .clock import Clock, NativeChip, Registers
from .elf import Image
from .nvic import Exceptions
from .timers import NativeIwdg as _NativeIwdg
from .timers import NativeTimer as _NativeTimer

__all__ = ["Mcu", "STACK_PAINT"]

STACK_PAINT = 0xA5A5A5A5
_MMIO_WINDOWS = ((0x40000000, 0x8000), (0x40010000, 0x4000), (0x40020000, 0x4000),
                 (0x48000000, 0x1800))
# with the native wake TIM2 and TIM3 (0x40000000, 2 KiB), IWDG (0x40003000) and the SCS are
# uc_clock.c's; the rest of the APB stays with the Python models
_NATIVE_WINDOWS = ((0x40000800, 0x2800), (0x40003400, 0x4C00), (0x40010000, 0x4000),
                   (0x40020000, 0x4000), (0x48000000, 0x1800))
_TIMERS_BASE, _IWDG_BASE = 0x40000000, 0x40003000
_REGIDS = (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3,
           A.UC_ARM_REG_R12, A.UC_ARM_REG_LR, A.UC_ARM_REG_PC, A.UC_ARM_REG_XPSR,
           A.UC_ARM_REG_SP, A.UC_ARM_REG_PRIMASK)
# SYSCFG CFGR1 MEM_MODE -> what 0x00000000 aliases (RM0091 9.1.1); 01 is the system memory
# (ST's ROM bootloader), which is not modelled
_SYSTEM_MEMORY = 0x1FFFC400
_ALIAS_BYTES = 0x8000
_RESET_FLAGS = {1: "IWDGRSTF", 2: "SFTRSTF", 3: "PINRSTF"}
_RESET_CODES = {v: k for k, v in _RESET_FLAGS.items()}
_NO_EVENT = (1 << 64) - 1
_WFI = 0xBF30
_CPSIE_I = 0xB662


class Mcu(Exceptions):
    CLOCK_HZ = 48_000_000
    FLASH_BASE = 0x08000000
    FLASH_BYTES = 32 * 1024
    SRAM_BASE = 0x20000000
    SRAM_BYTES = 6 * 1024

    def __init__(self, image: Image, name: str = "mcu", flash: bytes | None = None) -> None:
        self.image = image
        self.name = name
        self._events: list[tuple[int, int, Callable[[], None]]] = []  # the Python queue
        self._py_events: dict[int, Callable[[], None]] = {}  # native queue: seq -> callback
        self._seq = 0
        self._active: list[int] = []  # Python wake: exception numbers, innermost last
        self.faults: list[str] = []  # HardFaults taken, with their cause
        self.resets = 0
        self.watchdog_resets = 0
        self._error: BaseException | None = None
        self.reset_listeners: list[Callable[[], None]] = []  # run after every system reset
        self.uc = uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        self.native = clk_mod.native_available()
        self.reg = Registers(uc)
        # flash and SRAM in host buffers the native block hook reads code from
        self._flash_mem = ctypes.create_string_buffer(self.FLASH_BYTES)
        self._sram_mem = ctypes.create_string_buffer(self.SRAM_BYTES)
        uc.mem_map_ptr(self.FLASH_BASE, self.FLASH_BYTES, UC_PROT_ALL,
                       ctypes.addressof(self._flash_mem))
        # ``flash``: the chip's whole flash as it was at a power cut (default: the image)
        uc.mem_write(self.FLASH_BASE, flash if flash is not None
                     else image.flash_bytes(self.FLASH_BASE, self.FLASH_BYTES))
        uc.mem_map_ptr(self.SRAM_BASE, self.SRAM_BYTES, UC_PROT_ALL,
                       ctypes.addressof(self._sram_mem))
        self.models = per.MODELS(self)
        self.by_name = {m.name: m for m in self.models}
        self.rcc: per.Rcc = self.by_name["RCC"]  # type: ignore[assignment]
        self.flash: per.FlashInterface = self.by_name["Flash"]  # type: ignore[assignment]
        self.gpioa: per.Gpio = self.by_name["GPIOA"]  # type: ignore[assignment]
        self.usart1: per.Usart = self.by_name["USART1"]  # type: ignore[assignment]
        self.usart2: per.Usart = self.by_name["USART2"]  # type: ignore[assignment]
        self.adc: per.Adc = self.by_name["ADC"]  # type: ignore[assignment]
        self.syscfg: per.Syscfg = self.by_name["SYSCFG"]  # type: ignore[assignment]
        self.tim2: per.Timer = self.by_name["TIM2"]  # type: ignore[assignment]
        self.tim3: per.Timer = self.by_name["TIM3"]  # type: ignore[assignment]
        self.iwdg: per.Iwdg = self.by_name["IWDG"]  # type: ignore[assignment]
        self.scs = per.Scs(self)
        dev = svd.load()
        self._irq_of = [(m, dev.interrupt(m.name)) for m in
                        (self.usart1, self.usart2, self.tim2, self.tim3)]
        self._blocks: dict[int, per.Peripheral] = {}
        for m in self.models:
            for off in range(0, m.SIZE, 0x400):
                self._blocks[m.base + off] = m
        if self.native:
            # the wake in C (uc_clock.c): NVIC, SysTick, TIM2/TIM3, IWDG, the run loop and
            # the event queue; the Python models only tell it their interrupt lines
            self._irq_fns = [(m.irq_line, 1 << irq) for m, irq in self._irq_of[:2]]
            self.clock: Clock | NativeChip = NativeChip(uc, _REGIDS, self._native_tables(dev))
            self._lib = self.clock.lib
            self._ref = self.clock.ref
            self.tim2 = _NativeTimer(self, self.tim2, 0)  # type: ignore[assignment]
            self.tim3 = _NativeTimer(self, self.tim3, 1)  # type: ignore[assignment]
            self.iwdg = _NativeIwdg(self, self.iwdg)  # type: ignore[assignment]
            windows = _NATIVE_WINDOWS
        else:
            self._irq_fns = [(m.irq_line, 1 << irq) for m, irq in self._irq_of]
            self.clock = Clock(uc)
            windows = _MMIO_WINDOWS
            uc.mmio_map(self.scs.base, 0x1000, self._scs_read, None, self._scs_write, None)
        self._st = self.clock.state
        self._clk = self._st
        for base, size in windows:
            uc.mmio_map(base, size, self._mmio_read, base, self._mmio_write, base)
        # the boot alias: data accesses by the image (the core's vector fetches are the
        # harness's, through _st.vector_base)
        uc.mmio_map(0, _ALIAS_BYTES, self._alias_read, None, self._alias_write, None)
        uc.hook_add(UC_HOOK_MEM_WRITE, self._flash_store, begin=self.FLASH_BASE,
                    end=self.FLASH_BASE + self.FLASH_BYTES - 1)
        if not self.native:
            # the exception return is taken inside the run (see _intr), other CPU
            # exceptions end it as Unicorn does without the hook
            uc.hook_add(UC_HOOK_INTR, self._intr)
        self._intr_other: int | None = None
        self._run_limit = 0
        self.stack_bottom = image.symbol("_ebss")
        self.stack_top = image.symbol("_estack")
        # power-on: SRAM is painted below the initial stack, so the high-water mark is the
        # lowest word the image ever changed (startup only clears .data and .bss)
        paint = struct.pack("<I", STACK_PAINT) * ((self.stack_top - self.stack_bottom) // 4)
        uc.mem_write(self.stack_bottom, paint)
        self.rcc.set_reset_flag("PORRSTF")
        self._core_reset()

    # ------------------------------------------------------------------ state (in the C struct)
    @property
    def sleeping(self) -> bool:
        return bool(self._st.sleeping)

    @sleeping.setter
    def sleeping(self, value: bool) -> None:
        self._st.sleeping = bool(value)

    @property
    def busy_waiting(self) -> bool:
        return bool(self._st.busy_waiting)

    @busy_waiting.setter
    def busy_waiting(self, value: bool) -> None:
        self._st.busy_waiting = bool(value)

    @property
    def halted(self) -> bool:
        """Powered off (Chain.stop) or locked up."""
        return bool(self._st.halted)

    @halted.setter
    def halted(self, value: bool) -> None:
        self._st.halted = bool(value)

    @property
    def _idle(self) -> bool:
        """Asleep with nothing pending, until the next event."""
        return bool(self._st.idle)

    @_idle.setter
    def _idle(self, value: bool) -> None:
        self._st.idle = bool(value)

    @property
    def _reset_request(self) -> str | None:
        return _RESET_FLAGS.get(self._st.reset_request)

    @_reset_request.setter
    def _reset_request(self, flag: str | None) -> None:
        self._st.reset_request = _RESET_CODES.get(flag, 3) if flag else 0

    @property
    def exceptions_taken(self) -> int:
        return self._st.exceptions_taken

    @property
    def runs(self) -> int:
        """Unicorn runs (emu_start calls) since power-on."""
        return self._st.runs

    @property
    def active(self) -> list[int]:
        """Exception numbers being handled, innermost last."""
        if self.native:
            return list(self._st.active[:self._st.nactive])
        return self._active

    def _native_tables(self, dev: svd.Device) -> dict[str, object]:
        """The SVD's layout of the registers uc_clock.c models, in its orders."""
        tables: dict[str, object] = {}
        for name in ("TIM2", "TIM3"):
            m = self.by_name[name]
            assert isinstance(m, per.Timer)
            order = {r: k for k, r in enumerate(clk_mod.TIMER_REGS)}
            index = {off // 4: order[r] for off, r in m.by_offset.items()
                     if r in m.IMPLEMENTED}
            reset = [m.svd_reset(r) for r in clk_mod.TIMER_REGS]
            tables[name] = (index, reset, m.width_mask)
        w = self.by_name["IWDG"]
        order = {r: k for k, r in enumerate(clk_mod.IWDG_REGS)}
        tables["IWDG"] = ({off // 4: order[r] for off, r in w.by_offset.items()
                           if r in w.IMPLEMENTED}, [w.svd_reset(r) for r in clk_mod.IWDG_REGS])
        t2 = self.by_name["TIM2"]
        tables["timer_masks"] = (t2.bit("CR1", "CEN"), t2.bit("EGR", "UG"),
                                 t2.bit("DIER", "CC1IE"), t2.bit("SR", "CC1IF"))
        tables["irq"] = {"TIM2": dev.interrupt("TIM2"), "TIM3": dev.interrupt("TIM3")}
        tables["host_memory"] = (ctypes.addressof(self._flash_mem),
                                 ctypes.addressof(self._sram_mem))
        tables["bases"] = (self.by_name["TIM2"].base, self.by_name["IWDG"].base, self.scs.base)
        assert self.by_name["TIM3"].base == _TIMERS_BASE + 0x400
        assert (self.by_name["TIM2"].base, self.by_name["IWDG"].base) == (_TIMERS_BASE,
                                                                          _IWDG_BASE)
        return tables

    def _sync_lines(self) -> None:
        """The Python models' interrupt lines into the C struct (after anything that may
        change them: an access, an event, a reset)."""
        lines = 0
        for line, bit in self._irq_fns:
            if line():
                lines |= bit
        self._st.py_lines = lines

    # ------------------------------------------------------------------ time & events
    @property
    def cycles(self) -> int:
        """The chip's clock [cycles at 48 MHz]."""
        return self._clk.cycles

    @cycles.setter
    def cycles(self, value: int) -> None:
        self._clk.cycles = value

    @property
    def executed_cycles(self) -> int:
        """Cycles spent executing since power-on (the clock minus sleep)."""
        return self._clk.executed

    @executed_cycles.setter
    def executed_cycles(self, value: int) -> None:
        self._clk.executed = value

    def at(self, cycle: int, callback: Callable[[], None]) -> None:
        """Run ``callback`` when the chip's clock reaches ``cycle``."""
        if self.native:
            self._py_events[self._lib.rm_push(self._ref, cycle, 0, 0)] = callback
            return
        self._seq += 1
        heapq.heappush(self._events, (cycle, self._seq, callback))

    def next_event_cycle(self) -> int | None:
        if self.native:
            c = self._lib.rm_next_event(self._ref)
            return None if c == _NO_EVENT else c
        return self._events[0][0] if self._events else None

    @property
    def time_us(self) -> int:
        return self.cycles * 1_000_000 // self.CLOCK_HZ

    def _run_events(self) -> None:
        self._idle = False
        ev = self._events
        while ev and ev[0][0] <= self.cycles:
            _, _, cb = heapq.heappop(ev)
            cb()
            if self._reset_request:
                self._do_reset()

    # ------------------------------------------------------------------ memory hooks
    def _fail(self, exc: BaseException) -> None:
        if self._error is None and not self._st.error:
            self._error = exc
            self._st.error = 1
            self._st.info[0] = _ERR_PYTHON
        self.uc.emu_stop()

    def _model(self, address: int) -> per.Peripheral:
        m = self._blocks.get(address & ~0x3FF)
        if m is None:
            dev = svd.load()
            owner = next((p.name for p in dev.peripherals.values()
                          if p.base <= address < p.base + 0x400), None)
            raise per.UnimplementedRegister(
                f"access to {owner or 'unmapped peripheral space'} at {address:#010x}: "
                f"no model implements it")
        return m

    def _mmio_read(self, uc: Uc, offset: int, size: int, base: int) -> int:
        address = base + offset
        try:
            m = self._model(address)
            value = m.read(address - m.base, size)
        except BaseException as exc:  # noqa: BLE001 - re-raised after emu_start returns
            self._fail(exc)
            return 0
        if self.native:
            self._sync_lines()
        return value

    def _mmio_write(self, uc: Uc, offset: int, size: int, value: int, base: int) -> None:
        address = base + offset
        try:
            m = self._model(address)
            m.write(address - m.base, size, value)
        except BaseException as exc:  # noqa: BLE001
            self._fail(exc)
            return
        if self.native:
            self._sync_lines()

    def _scs_read(self, uc: Uc, offset: int, size: int, _: object) -> int:
        try:
            return self.scs.read(offset, size)
        except BaseException as exc:  # noqa: BLE001
            self._fail(exc)
            return 0

    def _scs_write(self, uc: Uc, offset: int, size: int, value: int, _: object) -> None:
        try:
            self.scs.write(offset, size, value)
        except BaseException as exc:  # noqa: BLE001
            self._fail(exc)

    def _flash_store(self, uc: Uc, access: int, address: int, size: int, value: int,
                     _: object) -> None:
        try:
            self.flash.program(address, size, value)
        except BaseException as exc:  # noqa: BLE001
            self._fail(exc)

    # ------------------------------------------------------------------ the boot alias
    def remap(self, mem_mode: int) -> None:
        """SYSCFG CFGR1 MEM_MODE was written: 0x00000000 now aliases main flash (00, 10),
        system memory (01) or SRAM (11); the next exception takes its vector there."""
        self._st.vector_base = (self.FLASH_BASE, _SYSTEM_MEMORY, self.FLASH_BASE,
                                self.SRAM_BASE)[mem_mode & 3]

    def _alias_target(self, offset: int, size: int) -> int:
        base = self._st.vector_base
        if base == _SYSTEM_MEMORY:
            raise per.ImageError(
                f"{self.name}: access to {offset:#010x} while SYSCFG_CFGR1.MEM_MODE = 01 "
                f"aliases the system memory (ST's ROM bootloader), which is not modelled")
        limit = self.SRAM_BYTES if base == self.SRAM_BASE else self.FLASH_BYTES
        if offset + size > limit:
            raise per.ImageError(f"{self.name}: access to {offset:#010x} beyond the "
                                 f"{'SRAM' if base == self.SRAM_BASE else 'flash'} aliased "
                                 f"at 0x00000000 (a bus fault on the chip)")
        return base + offset

    def _alias_read(self, uc: Uc, offset: int, size: int, _: object) -> int:
        try:
            address = self._alias_target(offset, size)
            return int.from_bytes(self.uc.mem_read(address, size), "little")
        except BaseException as exc:  # noqa: BLE001 - re-raised after emu_start returns
            self._fail(exc)
            return 0

    def _alias_write(self, uc: Uc, offset: int, size: int, value: int, _: object) -> None:
        try:
            address = self._alias_target(offset, size)
            if address < self.SRAM_BASE:
                raise per.ImageError(f"{self.name}: store to {offset:#010x}, main flash "
                                     f"through its alias (not modelled: program it at "
                                     f"{address:#010x} with FLASH_CR.PG)")
            self.uc.mem_write(address, (value & ((1 << (8 * size)) - 1)).to_bytes(size,
                                                                                 "little"))
        except BaseException as exc:  # noqa: BLE001
            self._fail(exc)

    def _vector_error(self, exc: int, address: int) -> per.ImageError:
        where = ("in system memory (SYSCFG_CFGR1.MEM_MODE = 01 aliases ST's ROM bootloader "
                 "at 0x00000000), which is not modelled" if address >= _SYSTEM_MEMORY and
                 address < self.SRAM_BASE else "not readable")
        return per.ImageError(f"{self.name}: exception {exc}: its vector at {address:#010x} "
                              f"is {where}")

    def flash_contents(self) -> bytes:
        """The whole 32 KiB of main flash as it is now (what survives a power cut)."""
        return self.flash_read(self.FLASH_BASE, self.FLASH_BYTES)

    def flash_read(self, address: int, size: int) -> bytes:
        return bytes(self.uc.mem_read(address, size))

    def flash_write(self, address: int, data: bytes) -> None:
        self.uc.mem_write(address, data)

    def read_u32(self, address: int) -> int:
        return int.from_bytes(self.uc.mem_read(address, 4), "little")

    # ------------------------------------------------------------------ reset
    def _core_reset(self) -> None:
        uc = self.uc
        # the boot pins select main flash: the vectors are read from it
        self._st.vector_base = self.FLASH_BASE
        sp, pc = self.read_u32(self.FLASH_BASE), self.read_u32(self.FLASH_BASE + 4)
        for r in range(A.UC_ARM_REG_R0, A.UC_ARM_REG_R12 + 1):
            uc.reg_write(r, 0)
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, 0xFFFFFFFF)
        uc.reg_write(A.UC_ARM_REG_PRIMASK, 0)
        uc.reg_write(A.UC_ARM_REG_XPSR, 0x01000000)
        uc.reg_write(A.UC_ARM_REG_PC, pc & ~1)
        self._active = []
        if self.native:
            self._lib.rm_core_reset(self._ref)
        self.sleeping = self.busy_waiting = self._idle = False

    def chip_reset(self, flag: str) -> None:
        """A system reset (IWDG, AIRCR.SYSRESETREQ, NRST): flag is the RCC_CSR flag it
        sets. Taken at the next instruction boundary."""
        self._reset_request = flag
        self.uc.emu_stop()

    def _do_reset(self) -> None:
        flag = self._reset_request or "PINRSTF"
        self._reset_request = None
        self._events = []
        if self.native:
            self._py_events.clear()
            self._lib.rm_chip_reset(self._ref)
        for m in self.models:
            m.reset()
        self.scs.reset()
        self.rcc.set_reset_flag(flag)
        if flag == "IWDGRSTF":
            self.watchdog_resets += 1
        self.resets += 1
        self.halted = False
        self._core_reset()
        for listener in self.reset_listeners:
            listener()
        if self.native:
            self._sync_lines()

    def power_off(self) -> None:
        """The supply is gone (a test's power cut, FlashInterface): the chip stops at this
        instruction and stays halted until a reset (pin_reset: the power back)."""
        self.halted = True
        self._clk.stopped = 1
        self.uc.emu_stop()

    def pin_reset(self) -> None:
        """NRST pulled low and released."""
        self._reset_request = "PINRSTF"
        self._do_reset()

    # ------------------------------------------------------------------ running
    def run_until(self, end_cycles: int) -> None:
        """Execute (or sleep) until the chip's clock reaches ``end_cycles``."""
        if self.native:
            code = self._lib.rm_run_until(self._ref, end_cycles)
            while code and self._after_native(code):
                code = self._lib.rm_run_until(self._ref, end_cycles)
            return
        if self._idle and not self.halted:
            # asleep with nothing pending: only an event can change that
            nxt = self.next_event_cycle()
            if nxt is None or nxt > end_cycles:
                if self.busy_waiting:
                    self.executed_cycles += max(0, end_cycles - self.cycles)
                self.cycles = max(self.cycles, end_cycles)
                return
        while not self.halted:
            if self._events and self._events[0][0] <= self.cycles:
                self._run_events()
            if self.cycles >= end_cycles:
                return
            if self.sleeping:
                if not self._any_pending():
                    self._idle = True
                    nxt = self.next_event_cycle()
                    to = end_cycles if nxt is None or nxt > end_cycles else nxt
                    if self.busy_waiting:
                        self.executed_cycles += to - self.cycles
                    self.cycles = to
                    continue
                self.sleeping = False
                self.busy_waiting = False
                if self.reg.read(A.UC_ARM_REG_PRIMASK) & 1:
                    # woken with interrupts masked (the board's sleep): run to the next
                    # block boundary, past its CPSIE, so the interrupt is taken there
                    if not self._cpsie():
                        self._execute(self.cycles + 1)
                    continue
            self._take_exception()
            if self.halted:
                return
            nxt = self.next_event_cycle()
            self._execute(end_cycles if nxt is None or nxt > end_cycles else nxt)
        self.cycles = max(self.cycles, end_cycles)

    def _after_native(self, code: int) -> bool:
        """What the C run loop hands back (uc_clock.c's RUN_*); True: run on."""
        st = self._st
        if code == _RUN_PY_EVENT:
            self._py_events.pop(st.py_seq)()
            if st.reset_request:
                self._do_reset()
            self._sync_lines()
            if st.error:
                raise self._native_error()
            return True
        if code == _RUN_RESET:
            self._do_reset()
            return True
        if code == _RUN_ERROR:
            raise self._native_error()
        if code == _RUN_HARDFAULT:
            self._hardfault(f"{UcError(st.info[0])} at pc {st.info[1]:#010x}")
            return True
        if code == _RUN_LOCKUP:
            self._lockup_native()
            return False
        raise per.ImageError(f"{self.name}: emulation stopped at {st.info[1]:#010x} for no "
                             f"reason")

    def _native_error(self) -> BaseException:
        """The error the C side stopped on, as the Python models would have raised it."""
        st = self._st
        kind, a, b, c = st.info
        st.error = 0
        st.info[0] = 0
        if self._error is not None or kind == _ERR_PYTHON:
            err, self._error = self._error, None
            return err or per.ImageError(f"{self.name}: an error without its exception")
        if kind == _ERR_UNIMPLEMENTED:
            model = (self.tim2.model, self.tim3.model, self.iwdg.model, self.scs)[a & 0xFF]
            try:
                if isinstance(model, per.Scs):
                    if a & 0x100:
                        model.write(b, c, 0)
                    else:
                        model.read(b, c)
                else:
                    model._reg(b, bool(a & 0x100))
            except per.ImageError as exc:
                return exc
            return per.UnimplementedRegister(f"{model.name}+{b:#x}: not implemented")
        if kind == _ERR_RETURN_THREAD:
            return per.ImageError(f"{self.name}: exception return to {a:#x} in thread mode")
        if kind == _ERR_RETURN_PSP:
            return per.ImageError(f"{self.name}: EXC_RETURN {a | 1:#x} (process stack) is "
                                  f"not used by this firmware")
        if kind == _ERR_VECTOR:
            return self._vector_error(a, b)
        if kind == _ERR_FRAME:
            return per.ImageError(f"{self.name}: exception frame at {a:#010x} unreadable")
        return per.ImageError(f"{self.name}: the event queue overflowed")

    def _cpsie(self) -> bool:
        """``_execute(cycles + 1)`` when the instruction at PC is ``cpsie i`` (the board's
        sleep wakes there), without starting Unicorn: QEMU ends a translation block after
        CPSIE, so that run is one 2-byte block, charged one cycle, and stops at PC + 2 with
        PRIMASK clear. Anything else (a flash store pending, another instruction): False."""
        pc = self.reg.read(A.UC_ARM_REG_PC)
        if not self.FLASH_BASE <= pc < self.FLASH_BASE + self.FLASH_BYTES - 2 or \
                self.reg.mem_u16(pc) != _CPSIE_I:
            return False
        clk = self._clk
        self._idle = False
        self.reg.write(A.UC_ARM_REG_PRIMASK, 0)
        self.reg.write(A.UC_ARM_REG_PC, pc + 2)
        clk.cycles += 1
        clk.executed += 1
        return True

    def _execute(self, stop_cycles: int) -> None:
        uc = self.uc
        clk = self._clk
        clk.stop_cycles = self._run_limit = stop_cycles
        clk.stopped = clk.spin = 0
        self._idle = False
        pc = self.reg.read(A.UC_ARM_REG_PC)
        self._st.runs += 1
        try:
            uc.emu_start(pc | 1, 0)
            if self._intr_other is not None and self._error is None:
                self._intr_other = None
                raise UcError(UC_ERR_EXCEPTION)
        except UcError as exc:
            self._intr_other = None
            pc = self.reg.read(A.UC_ARM_REG_PC)
            if self._error is not None:
                pass
            elif exc.errno == UC_ERR_EXCEPTION and pc >= 0xFFFFFFF0:
                self._return(pc)
                return
            else:
                self._hardfault(f"{exc} at pc {pc:#010x}")
                return
        if self._error is not None:
            err, self._error = self._error, None
            raise err
        if self._reset_request:
            self._do_reset()
            return
        if clk.spin:
            # `b .`: nothing changes until an interrupt, so the chip sleeps through it,
            # busy (its cycles count as executed): a hung loop or Default_Handler
            self.sleeping = self.busy_waiting = True
            return
        if clk.stopped:
            return
        pc = self.reg.read(A.UC_ARM_REG_PC)
        if self.reg.mem_u16(pc - 2) == _WFI:
            self.sleeping = True
            return
        raise per.ImageError(f"{self.name}: emulation stopped at {pc:#010x} for no reason")

    # ------------------------------------------------------------------ what the plant sees
    def heater_duty(self) -> float:
        """The MOSFET gate's duty: TIM3 CH1 when PA6 is AF1, the ODR bit when it is an
        output, off (gate pull-down) otherwise."""
        if self.halted:
            return 0.0
        mode = self.gpioa.mode(6)
        if mode == 2 and self.gpioa.af(6) == 1:
            return self.tim3.pwm_duty()
        if mode == 1:
            return 1.0 if self.gpioa.regs["ODR"] & (1 << 6) else 0.0
        return 0.0

    def stack_high_water_bytes(self) -> int:
        """Deepest stack use since power-on: bytes below the top that are not the paint."""
        data = bytes(self.uc.mem_read(self.stack_bottom, self.stack_top - self.stack_bottom))
        words = struct.unpack(f"<{len(data) // 4}I", data)
        for k, w in enumerate(words):
            if w != STACK_PAINT:
                return self.stack_top - (self.stack_bottom + 4 * k)
        return 0
