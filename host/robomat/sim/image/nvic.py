"""The Cortex-M0 exception model of :class:`~robomat.sim.image.mcu.Mcu` (Unicorn has no
NVIC): which exception is pending and at what priority, entry (the 8-word frame, IPSR,
EXC_RETURN in LR, the vector) and return, HardFault and lockup. ``uc_clock.c`` runs the same
rules natively when it is built (``self.native``); these methods are the rules and the
fallback. :class:`Exceptions` is a part of ``Mcu``, split out by concern: it uses the chip's
registers, SCS model, clock and event state.
"""

from __future__ import annotations

from unicorn import Uc, UcError
from unicorn import arm_const as A

from . import peripherals as per
from .clock import RUN_ERROR as _RUN_ERROR
from .clock import RUN_LOCKUP as _RUN_LOCKUP

__all__ = ["Exceptions"]

_FRAME_REGS = (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3,
               A.UC_ARM_REG_R12, A.UC_ARM_REG_LR, A.UC_ARM_REG_PC, A.UC_ARM_REG_XPSR)
_FRAME_REGS_SP = _FRAME_REGS + (A.UC_ARM_REG_SP,)
_ENTRY_REGS = (A.UC_ARM_REG_SP, A.UC_ARM_REG_LR, A.UC_ARM_REG_XPSR, A.UC_ARM_REG_PC)
_HARDFAULT = 3
_SYSTICK = 15


class Exceptions:
    """Pending, priority, entry and return of the chip's exceptions (a part of ``Mcu``)."""

    def irq_lines(self) -> int:
        if self.native:
            lines = self._st.py_lines
            for (_, irq), tim in zip(self._irq_of[2:], (self.tim2, self.tim3), strict=True):
                regs = tim.regs
                if regs["DIER"] & regs["SR"] & tim.model._cc1if:
                    lines |= 1 << irq
            return lines
        lines = 0
        for line, bit in self._irq_fns:
            if line():
                lines |= bit
        return lines

    def _any_pending(self) -> bool:
        """``bool(self._pending())``, without building the list."""
        scs = self.scs
        if scs.systick_pending:
            return True
        enabled = scs.enabled
        if scs.pending & enabled:
            return True
        for line, bit in self._irq_fns:
            if enabled & bit and line():
                return True
        return False

    def _priority(self, exc: int) -> int:
        if exc == 2:
            return -2
        if exc == _HARDFAULT:
            return -1
        if exc == _SYSTICK:
            return self.scs.systick_priority()
        if exc >= 16:
            return self.scs.irq_priority(exc - 16)
        return self.scs.shpr2 >> 30 if exc == 11 else 0

    def _pending(self) -> list[int]:
        out = [_SYSTICK] if self.scs.systick_pending else []
        bits = (self.scs.pending | self.irq_lines()) & self.scs.enabled
        irq = 0
        while bits:
            if bits & 1:
                out.append(16 + irq)
            bits >>= 1
            irq += 1
        return out

    def icsr(self) -> int:
        if self.native:
            return self._lib.rm_icsr(self._ref)
        active = self.active[-1] if self.active else 0
        pend = self._pending()
        return active | ((min(pend) if pend else 0) << 12) | (
            (1 << 26) if self.scs.systick_pending else 0)

    def _take_exception(self) -> bool:
        if not self._any_pending():
            return False
        pend = self._pending()
        if not pend:
            return False
        current = min((self._priority(e) for e in self.active), default=4)
        if self.reg.read(A.UC_ARM_REG_PRIMASK) & 1:
            current = min(current, 0)
        best = min(pend, key=lambda e: (self._priority(e), e))
        if self._priority(best) >= current:
            return False
        self._enter(best)
        return True

    def _enter(self, exc: int) -> None:
        if self.native:
            code = self._lib.rm_enter(self._ref, exc)
            if code == _RUN_LOCKUP:
                self._lockup_native()
            elif code == _RUN_ERROR:
                raise self._native_error()
            return
        if exc == _SYSTICK:
            self.scs.systick_pending = False
        elif exc >= 16:
            self.scs.pending &= ~(1 << (exc - 16))
        values = self.reg.read_many(_FRAME_REGS_SP)
        sp = values.pop()
        xpsr = values[7] | 0x01000000
        if sp & 4:  # the frame is 8-byte aligned; bit 9 of the stacked xPSR says so
            sp -= 4
            xpsr |= 1 << 9
        sp -= 32
        if sp < self.SRAM_BASE:
            self._lockup(f"stack overflow into {sp:#010x} on exception {exc} entry")
            return
        values[7] = xpsr
        self.reg.write_frame(sp, values)
        ipsr = values[7] & 0x1FF
        try:
            vector = self.read_u32(self._st.vector_base + 4 * exc)
        except UcError:
            raise self._vector_error(exc, self._st.vector_base + 4 * exc) from None
        self.reg.write_many(_ENTRY_REGS, (sp, 0xFFFFFFF9 if ipsr == 0 else 0xFFFFFFF1,
                                          0x01000000 | exc, vector & ~1))
        self._active.append(exc)
        self.sleeping = self.busy_waiting = False
        self._st.exceptions_taken += 1
        self.cycles += 16
        self.executed_cycles += 16

    def _return(self, pc: int) -> None:
        if not self.active:
            raise per.ImageError(f"{self.name}: exception return to {pc:#x} in thread mode")
        if pc & 0xF not in (0x8, 0x0):
            raise per.ImageError(f"{self.name}: EXC_RETURN {pc | 1:#x} (process stack) is "
                                 f"not used by this firmware")
        sp = self.reg.read(A.UC_ARM_REG_SP)
        values = list(self.reg.read_frame(sp))
        sp += 32 + (4 if values[7] & (1 << 9) else 0)
        values[6] &= ~1
        values[7] &= ~(1 << 9)
        values.append(sp)
        self.reg.write_many(_FRAME_REGS_SP, values)
        self._active.pop()
        self.cycles += 16
        self.executed_cycles += 16

    def _intr(self, uc: Uc, intno: int, _: object) -> None:
        """A CPU exception inside a run. EXC_RETURN (EXCP_EXCEPTION_EXIT, 8): the frame is
        popped here and the run goes on at the restored PC exactly when the harness would
        have started the next run there at once: no error or reset request, nothing
        pending, and the run's bound lowered to the chip's next event (the block hook then
        ends the run before the next block if an event is already due). Anything else ends
        the run as Unicorn's UC_ERR_EXCEPTION would (same pc), handled in _execute."""
        clk = self._clk
        if intno != 8:
            self._intr_other = intno
            clk.stopped = 1
            uc.emu_stop()
            return
        try:
            self._return(self.reg.read(A.UC_ARM_REG_PC))
        except BaseException as exc:  # noqa: BLE001 - re-raised after emu_start returns
            clk.stopped = 1
            self._fail(exc)
            return
        if self._error is not None or self._reset_request or self.halted or \
                self._any_pending():
            clk.stopped = 1
            uc.emu_stop()
            return
        ev = self._events
        if ev and ev[0][0] < self._run_limit:
            clk.stop_cycles = ev[0][0]
        else:
            clk.stop_cycles = self._run_limit

    def _lockup(self, why: str) -> None:
        self.faults.append(why)
        self.halted = True

    def _lockup_native(self) -> None:
        info = self._st.info
        self._lockup(f"stack overflow into {info[1]:#010x} on exception {info[0]} entry")

    def _hardfault(self, why: str) -> None:
        if _HARDFAULT in self.active or 2 in self.active:
            self._lockup(f"lockup: {why} inside the HardFault handler")
            return
        self.faults.append(why)
        self._enter(_HARDFAULT)
