"""The counters of the chip: TIM2/TIM3 (compare and PWM), the independent watchdog, and the
Cortex-M0 system control space (SysTick, the NVIC's state, the SCB), each scheduling its
next event on the chip's queue (``mcu.at``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import svd
from .clock import TIMER_REGS
from .mmio import Peripheral, UnimplementedRegister

if TYPE_CHECKING:
    from .mcu import Mcu

__all__ = ["Timer", "Iwdg", "Scs", "NativeTimer", "NativeIwdg"]


class Timer(Peripheral):
    """Up-counting TIM2/TIM3: CNT = cycles / (PSC + 1) since the last write of CNT or UG,
    compare 1 sets CC1IF (and interrupts with CC1IE) when CNT reaches CCR1; PWM mode 1 on
    CH1: the duty is CCR1 / (ARR + 1) (above ARR: always on). PSC and ARR take effect at
    UG (the board writes UG after them); CCR1 preload is applied at once (a period is
    0.68 ms, the plant's step is 10 ms)."""

    IMPLEMENTED = frozenset({"CR1", "CR2", "SMCR", "DIER", "SR", "EGR", "CCMR1", "CCMR2",
                             "CCER", "CNT", "PSC", "ARR", "CCR1", "CCR2", "CCR3", "CCR4"})

    def __init__(self, mcu: Mcu, svd_name: str, width_bits: int) -> None:
        self.width_mask = (1 << width_bits) - 1
        super().__init__(mcu, svd_name)
        self._cc1if = self.bit("SR", "CC1IF")
        self._cc1ie = self.bit("DIER", "CC1IE")

    def reset(self) -> None:
        super().reset()
        self.origin = 0          # cycle at which CNT was cnt0
        self.cnt0 = 0
        self.psc = 0             # the prescaler in effect
        self.running = False
        self.gen = getattr(self, "gen", 0) + 1
        self._sched_at: int | None = None  # the compare-1 event on the queue, if current
        self._sched_gen = -1

    def _cnt(self) -> int:
        if not self.running:
            return self.cnt0
        ticks = (self.mcu.cycles - self.origin) // (self.psc + 1)
        arr = self.regs["ARR"] & self.width_mask
        return (self.cnt0 + ticks) % (arr + 1) if arr else 0

    def read_CNT(self) -> int:
        return self._cnt()

    def _rebase(self, cnt: int) -> None:
        self.cnt0 = cnt
        self.origin = self.mcu.cycles
        self._schedule()

    def write_CNT(self, value: int) -> None:
        self._rebase(value & self.width_mask)

    def write_PSC(self, value: int) -> None:
        self.regs["PSC"] = value & 0xFFFF

    def write_EGR(self, value: int) -> None:
        if value & self.bit("EGR", "UG"):
            self.psc = self.regs["PSC"]
            self._rebase(0)

    def write_CR1(self, value: int) -> None:
        cnt = self._cnt()
        self.regs["CR1"] = value
        self.running = bool(value & self.bit("CR1", "CEN"))
        self._rebase(cnt)

    def write_CCR1(self, value: int) -> None:
        self.regs["CCR1"] = value & self.width_mask
        self._schedule()

    def write_DIER(self, value: int) -> None:
        self.regs["DIER"] = value
        self._schedule()

    def write_SR(self, value: int) -> None:
        self.regs["SR"] &= value  # rc_w0

    def write_ARR(self, value: int) -> None:
        self.regs["ARR"] = value & self.width_mask
        self._schedule()

    def _schedule(self) -> None:
        """The next compare-1 match as an event (only needed when it interrupts). When the
        match already on the queue (its generation still current) is at the same cycle, it
        stands: the board's sleep writes the same CCR1 every time round its loop."""
        if not self.running or not self.regs["DIER"] & self._cc1ie:
            self.gen += 1
            return
        arr = self.regs["ARR"] & self.width_mask
        target = self.regs["CCR1"]
        if target > arr:
            self.gen += 1
            return
        now = self._cnt()
        ticks = (target - now) % (arr + 1)
        if ticks == 0:
            ticks = arr + 1
        tick_cycles = self.psc + 1
        # cycle at which CNT becomes `target`: the counter advanced at origin + k * (psc+1)
        elapsed = (self.mcu.cycles - self.origin) // tick_cycles
        at = self.origin + (elapsed + ticks) * tick_cycles
        if at == self._sched_at and self._sched_gen == self.gen:
            return
        self.gen += 1
        gen = self._sched_gen = self.gen
        self._sched_at = at
        self.mcu.at(at, lambda: self._match(gen))

    def _match(self, gen: int) -> None:
        if gen != self.gen:
            return
        self._sched_at = None
        self.regs["SR"] |= self._cc1if
        self._schedule()

    def irq_line(self) -> bool:
        return bool(self.regs["DIER"] & self.regs["SR"] & self._cc1if)

    def pwm_duty(self) -> float:
        """Fraction of the period CH1 is high (PWM mode 1, CC1E set, counter running)."""
        if not self.running or not self.regs["CCER"] & self.bit("CCER", "CC1E"):
            return 0.0
        oc1m = (self.regs["CCMR1"] >> 4) & 7
        if oc1m != 6:
            return 0.0
        period = (self.regs["ARR"] & self.width_mask) + 1
        return min(1.0, self.regs["CCR1"] / period)


class Iwdg(Peripheral):
    """KR keys (start, unlock, refresh), PR/RLR write-protected until unlocked, the down
    counter at the LSI's nominal 40 kHz / prescaler: at zero the chip resets."""

    SVD_NAME = "IWDG"
    IMPLEMENTED = frozenset({"KR", "PR", "RLR", "SR", "WINR"})
    LSI_HZ = 40_000

    def reset(self) -> None:
        super().reset()
        self.started = False
        self.unlocked = False
        self.gen = getattr(self, "gen", 0) + 1
        self.expiry = 0
        self.refreshes = 0

    def read_KR(self) -> int:
        return 0

    def write_KR(self, value: int) -> None:
        key = value & 0xFFFF
        if key == 0xCCCC:
            self.started = True
            self._reload()
        elif key == 0xAAAA:
            self.refreshes += 1
            if self.started:
                self._reload()
        elif key == 0x5555:
            self.unlocked = True
        else:
            self.unlocked = False

    def _guard(self, name: str, value: int) -> None:
        if self.unlocked:
            self.regs[name] = value

    def write_PR(self, value: int) -> None:
        self._guard("PR", value & 7)

    def write_RLR(self, value: int) -> None:
        self._guard("RLR", value & 0xFFF)

    def write_WINR(self, value: int) -> None:
        self._guard("WINR", value & 0xFFF)

    def write_SR(self, value: int) -> None:
        pass

    def timeout_cycles(self) -> int:
        divider = 4 << min(self.regs["PR"], 6)
        return (self.regs["RLR"] + 1) * divider * self.mcu.CLOCK_HZ // self.LSI_HZ

    def _reload(self) -> None:
        self.gen += 1
        gen = self.gen
        self.expiry = self.mcu.cycles + self.timeout_cycles()
        self.mcu.at(self.expiry, lambda: self._expired(gen))

    def _expired(self, gen: int) -> None:
        if gen == self.gen and self.started:
            self.mcu.chip_reset("IWDGRSTF")


class Scs(Peripheral):
    """The Cortex-M0 system control space: SysTick, NVIC, SCB (ICSR, AIRCR, SCR, SHPR).

    SysTick counts the processor clock down from RVR; reaching zero sets COUNTFLAG and
    pends the exception when TICKINT is set. The NVIC state (enable, pending, priority) is
    kept here and read by the chip's exception logic.
    """

    SIZE = 0x1000

    def __init__(self, mcu: Mcu) -> None:
        dev = svd.load()
        self.parts = {name: dev[name] for name in ("STK", "NVIC", "SCB")}
        self.mcu = mcu
        self.name = "SCS"
        self.base = 0xE000E000
        self.reset()

    def reset(self) -> None:
        self.stk_csr = 0
        self.rvr = 0
        self.origin = 0
        self.gen = getattr(self, "gen", 0) + 1
        self.enabled = 0     # NVIC ISER
        self.pending = 0     # NVIC ISPR (software and latched peripheral pends)
        self.ipr = [0] * 8
        self.shpr2 = 0
        self.shpr3 = 0
        self.systick_pending = False
        self.scr = 0

    def _name(self, offset: int) -> str:
        address = self.base + offset
        for pname, p in self.parts.items():
            for r in p.registers.values():
                if p.base + r.offset == address & ~3:
                    return f"{pname}.{r.name}"
        return f"SCS+{offset:#x}"

    def _systick_period(self) -> int:
        return (self.rvr & 0xFFFFFF) + 1

    def _schedule_tick(self) -> None:
        self.gen += 1
        if not self.stk_csr & 1 or self.rvr == 0:
            return
        gen = self.gen
        period = self._systick_period()
        k = (self.mcu.cycles - self.origin) // period + 1
        self.mcu.at(self.origin + k * period, lambda: self._tick(gen))

    def _tick(self, gen: int) -> None:
        if gen != self.gen:
            return
        self.stk_csr |= 1 << 16
        if self.stk_csr & 2:
            self.systick_pending = True
        self._schedule_tick()

    def read(self, offset: int, size: int) -> int:
        if size != 4 or offset & 3:
            raise UnimplementedRegister(f"{size}-byte access to {self._name(offset)}")
        if offset == 0x010:
            v = self.stk_csr
            self.stk_csr &= ~(1 << 16)
            return v
        if offset == 0x014:
            return self.rvr
        if offset == 0x018:
            if not self.stk_csr & 1:
                return 0
            period = self._systick_period()
            return (period - 1 - (self.mcu.cycles - self.origin) % period) & 0xFFFFFF
        if offset == 0x01C:
            return 0x4000_0000 | (self.mcu.CLOCK_HZ // 100 - 1)  # NOREF, 10 ms = TENMS
        if offset in (0x100, 0x180):
            return self.enabled
        if offset in (0x200, 0x280):
            return self.pending | self.mcu.irq_lines()
        if 0x400 <= offset < 0x420:
            return self.ipr[(offset - 0x400) // 4]
        if offset == 0xD00:
            return 0x410CC200  # CPUID: Cortex-M0 r0p0
        if offset == 0xD04:
            return self.mcu.icsr()
        if offset == 0xD0C:
            return 0xFA050000
        if offset == 0xD10:
            return self.scr
        if offset == 0xD1C:
            return self.shpr2
        if offset == 0xD20:
            return self.shpr3
        raise UnimplementedRegister(f"read of {self._name(offset)} ({self.base + offset:#010x}):"
                                    f" not implemented by the Scs model")

    def write(self, offset: int, size: int, value: int) -> None:
        if size != 4 or offset & 3:
            raise UnimplementedRegister(f"{size}-byte access to {self._name(offset)}")
        if offset == 0x010:
            self.stk_csr = value & 0x7
            self.origin = self.mcu.cycles
            self._schedule_tick()
        elif offset == 0x014:
            self.rvr = value & 0xFFFFFF
        elif offset == 0x018:
            self.origin = self.mcu.cycles  # any write clears the counter (reloads)
            self.stk_csr &= ~(1 << 16)
            self._schedule_tick()
        elif offset == 0x100:
            self.enabled |= value
        elif offset == 0x180:
            self.enabled &= ~value
        elif offset == 0x200:
            self.pending |= value
        elif offset == 0x280:
            self.pending &= ~value
        elif 0x400 <= offset < 0x420:
            self.ipr[(offset - 0x400) // 4] = value & 0xC0C0C0C0
        elif offset == 0xD04:
            if value & (1 << 25):
                self.systick_pending = False
            if value & (1 << 26):
                self.systick_pending = True
        elif offset == 0xD0C:
            if value >> 16 == 0x05FA and value & 4:
                self.mcu.chip_reset("SFTRSTF")
        elif offset == 0xD10:
            self.scr = value & 0x16
        elif offset == 0xD1C:
            self.shpr2 = value & 0xC0000000
        elif offset == 0xD20:
            self.shpr3 = value & 0xC0C00000
        else:
            raise UnimplementedRegister(f"write to {self._name(offset)} "
                                        f"({self.base + offset:#010x}): not implemented by "
                                        f"the Scs model")

    def irq_priority(self, irq: int) -> int:
        return (self.ipr[irq // 4] >> (8 * (irq % 4) + 6)) & 3

    def systick_priority(self) -> int:
        return (self.shpr3 >> 30) & 3


class NativeTimer:
    """TIM2 / TIM3 when uc_clock.c models them: the Python model's SVD layout, the state
    read from C (what heater_duty and a debugger need)."""

    def __init__(self, mcu: Mcu, model: Timer, k: int) -> None:
        self.mcu, self.model, self.k = mcu, model, k
        self.name, self.base, self.width_mask = model.name, model.base, model.width_mask
        self.bit = model.bit

    @property
    def regs(self) -> dict[str, int]:
        get = self.mcu._lib.rm_tim_get
        return {r: get(self.mcu._ref, self.k, i) for i, r in enumerate(TIMER_REGS)}

    @property
    def running(self) -> bool:
        return bool(self.mcu._lib.rm_tim_get(self.mcu._ref, self.k, len(TIMER_REGS)))

    def pwm_duty(self) -> float:
        return Timer.pwm_duty(self)  # type: ignore[arg-type]


class NativeIwdg:
    """The IWDG when uc_clock.c models it."""

    def __init__(self, mcu: Mcu, model: Iwdg) -> None:
        self.mcu, self.model = mcu, model
        self.name, self.base = model.name, model.base

    @property
    def refreshes(self) -> int:
        return self.mcu._lib.rm_iwdg_get(self.mcu._ref, 0)

    @property
    def started(self) -> bool:
        return bool(self.mcu._lib.rm_iwdg_get(self.mcu._ref, 1))
