"""Models of the STM32F042 peripherals the board drives, register for register.

Each model is a :class:`Peripheral`: its registers, their offsets and reset values come from
the SVD (``svd.py``); a model lists the registers it implements (plain storage unless it has
a ``read_X`` / ``write_X`` method) and any other access raises
:class:`UnimplementedRegister` naming the register, never a silent zero. Time is the chip's
cycle counter (``mcu.cycles``, 48 MHz); a model that must act later (a byte leaving the shift
register, a compare match, the watchdog running out) puts an event on the chip's queue with
``mcu.at(cycle, callback)`` and cancels stale ones with a generation number.

How to add a peripheral: subclass :class:`Peripheral` with its SVD name and ``IMPLEMENTED``
registers, write ``read_<REG>`` / ``write_<REG>`` for those with behaviour (``value`` is the
whole 32-bit register; byte and half-word accesses are merged by the base class), and list
it in :func:`MODELS`. Its interrupt line is ``irq_line()``, polled by the NVIC model. The
base class is in ``mmio.py``, the counters (the timers, the watchdog, SysTick with the
NVIC) in ``timers.py``; this module re-exports them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from .mmio import ImageError, Peripheral, UnimplementedRegister
from .timers import Iwdg, Scs, Timer

if TYPE_CHECKING:
    from .mcu import Mcu

__all__ = ["ImageError", "UnimplementedRegister", "Peripheral", "Rcc", "FlashInterface", "Syscfg",
           "Gpio", "Usart", "Adc", "Timer", "Iwdg", "Scs", "MODELS"]


class Rcc(Peripheral):
    """Ready flags follow their enables at once; SWS follows SW; CSR's reset flags."""

    SVD_NAME = "RCC"
    IMPLEMENTED = frozenset({"CR", "CFGR", "CIR", "AHBENR", "APB2ENR", "APB1ENR", "CSR",
                             "CR2", "CFGR2", "CFGR3", "BDCR", "AHBRSTR", "APB1RSTR",
                             "APB2RSTR"})

    def reset(self) -> None:
        flags = self.regs.get("CSR", 0) & 0xFF000000 if self.regs else 0
        super().reset()
        self.regs["CSR"] |= flags

    def write_CR(self, value: int) -> None:
        for on, rdy in (("HSION", "HSIRDY"), ("HSEON", "HSERDY"), ("PLLON", "PLLRDY")):
            value = (value | self.bit("CR", rdy)) if value & self.bit("CR", on) \
                else (value & ~self.bit("CR", rdy))
        self.regs["CR"] = value

    def write_CFGR(self, value: int) -> None:
        sw = self.field("CFGR", "SW")
        sws = self.field("CFGR", "SWS")
        value = (value & ~sws.mask) | (((value & sw.mask) >> sw.bit_offset) << sws.bit_offset)
        self.regs["CFGR"] = value

    def write_CR2(self, value: int) -> None:
        if value & self.bit("CR2", "HSI14ON"):
            value |= self.bit("CR2", "HSI14RDY")
        self.regs["CR2"] = value

    def write_CSR(self, value: int) -> None:
        flags = self.regs["CSR"] & 0xFE000000
        if value & self.bit("CSR", "RMVF"):
            flags = 0
        if value & self.bit("CSR", "LSION"):
            value |= self.bit("CSR", "LSIRDY")
        else:
            value &= ~self.bit("CSR", "LSIRDY")
        self.regs["CSR"] = (value & 0x00FFFFFF) | flags

    def set_reset_flag(self, name: str) -> None:
        self.regs["CSR"] = (self.regs["CSR"] & ~self.bit("CSR", "RMVF")) \
            | self.bit("CSR", name)


class FlashInterface(Peripheral):
    """ACR; KEYR unlock sequence; page erase (PER, AR, STRT) and half-word programming (PG)
    of the main flash, with EOP / PGERR / WRPRTERR as in RM0091 3.2.

    Power cuts (tests): ``ops`` counts the page erases and half-words since the chip's
    last reset; with ``cut_at = k`` the k-th of them is torn - an erase clears only the
    first half of the page, a half-word keeps only its low byte (the high one stays
    erased) - and the power is gone: the chip halts at once (it sends nothing more) until
    the next reset, which is the power coming back (``cut_at`` is cleared by it)."""

    SVD_NAME = "Flash"
    IMPLEMENTED = frozenset({"ACR", "KEYR", "SR", "CR", "AR", "OBR", "WRPR"})
    KEYS = (0x45670123, 0xCDEF89AB)
    PAGE_BYTES = 1024

    def reset(self) -> None:
        torn = getattr(self, "_torn", None)
        if torn is not None:
            # the core's store completed after the write hook: put back what the cut left
            self.mcu.flash_write(torn[0], torn[1])
        super().reset()
        self._key_step = 0
        self.ops = 0
        self.cut_at = 0
        self.powered_off = False
        self._torn: tuple[int, bytes] | None = None

    def _operation(self) -> bool:
        """Count one erase or half-word: False when the power fails in it."""
        self.ops += 1
        return not (self.cut_at and self.ops == self.cut_at)

    def _power_cut(self) -> None:
        self.powered_off = True
        self.mcu.power_off()

    def write_ACR(self, value: int) -> None:
        # PRFTBS (read-only) follows PRFTBE
        prft = self.bit("ACR", "PRFTBE")
        value = (value & ~self.bit("ACR", "PRFTBS")) | (
            self.bit("ACR", "PRFTBS") if value & prft else 0)
        self.regs["ACR"] = value

    def write_KEYR(self, value: int) -> None:
        if value == self.KEYS[self._key_step]:
            self._key_step += 1
            if self._key_step == 2:
                self.regs["CR"] &= ~self.bit("CR", "LOCK")
                self._key_step = 0
        else:  # a wrong key locks the interface until the next reset (RM0091 3.2.2)
            self._key_step = 0
            self.regs["CR"] |= self.bit("CR", "LOCK")

    def write_SR(self, value: int) -> None:
        clear = value & (self.bit("SR", "EOP") | self.bit("SR", "PGERR")
                         | self.bit("SR", "WRPRT"))
        self.regs["SR"] &= ~clear

    def write_CR(self, value: int) -> None:
        if self.regs["CR"] & self.bit("CR", "LOCK"):
            value = self.regs["CR"] | (value & self.bit("CR", "LOCK"))
            self.regs["CR"] = value
            return
        self.regs["CR"] = value
        if value & self.bit("CR", "STRT") and value & self.bit("CR", "PER"):
            page = (self.regs["AR"] - self.mcu.FLASH_BASE) // self.PAGE_BYTES
            if 0 <= page < self.mcu.FLASH_BYTES // self.PAGE_BYTES:
                whole = self._operation()
                self.mcu.flash_write(self.mcu.FLASH_BASE + page * self.PAGE_BYTES,
                                     b"\xff" * (self.PAGE_BYTES if whole
                                                else self.PAGE_BYTES // 2))
                if not whole:
                    self._power_cut()
                    return
                self.regs["SR"] |= self.bit("SR", "EOP")
            self.regs["CR"] &= ~self.bit("CR", "STRT")

    def program(self, address: int, size: int, value: int) -> None:
        """A store to main flash (the chip's write hook calls this)."""
        if not self.regs["CR"] & self.bit("CR", "PG") or self.regs["CR"] & self.bit("CR",
                                                                                    "LOCK"):
            raise ImageError(f"store to flash {address:#010x} without FLASH_CR.PG "
                             f"(the bus would fault)")
        if size != 2 or address & 1:
            raise ImageError(f"flash programming is by aligned half-words, got a {size}-byte "
                             f"store at {address:#010x}")
        old = int.from_bytes(self.mcu.flash_read(address, 2), "little")
        if old != 0xFFFF and value != 0:
            self.regs["SR"] |= self.bit("SR", "PGERR")
            return
        if not self._operation():
            self._torn = (address, bytes([value & 0xFF, old >> 8]))
            self.mcu.flash_write(address, self._torn[1])
            self._power_cut()
            return
        self.mcu.flash_write(address, (value & 0xFFFF).to_bytes(2, "little"))
        self.regs["SR"] |= self.bit("SR", "EOP")


class Syscfg(Peripheral):
    """CFGR1 as stored; its MEM_MODE selects what the block at 0x00000000 aliases (RM0091
    9.1.1): main flash (00, 10), system memory (01: not modelled, an access through it is an
    error naming it) or SRAM (11). The Cortex-M0 has no VTOR: an application behind a
    bootloader copies its vectors to SRAM and sets 11, and the core then takes its
    exception vectors through the alias. Takes effect at once (the chip's ``remap``)."""

    SVD_NAME = "SYSCFG"
    IMPLEMENTED = frozenset({"CFGR1"})

    def write_CFGR1(self, value: int) -> None:
        self.regs["CFGR1"] = value
        self.mcu.remap(self.mem_mode())

    def mem_mode(self) -> int:
        f = self.field("CFGR1", "MEM_MODE")
        return (self.regs["CFGR1"] & f.mask) >> f.bit_offset


class Gpio(Peripheral):
    """Pin configuration as stored, BSRR/BRR onto ODR, IDR = ODR for outputs, pulls for
    inputs (the board's inputs are UART RX lines, idle high)."""

    SVD_NAME = "GPIOA"
    IMPLEMENTED = frozenset({"MODER", "OTYPER", "OSPEEDR", "PUPDR", "IDR", "ODR", "BSRR",
                             "LCKR", "AFRL", "AFRH", "BRR"})

    def write_BSRR(self, value: int) -> None:
        self.regs["ODR"] = (self.regs["ODR"] | (value & 0xFFFF)) & ~(value >> 16)

    def read_BSRR(self) -> int:
        return 0

    def write_BRR(self, value: int) -> None:
        self.regs["ODR"] &= ~(value & 0xFFFF)

    def write_IDR(self, value: int) -> None:
        pass  # read-only

    def read_IDR(self) -> int:
        idr = 0
        for pin in range(16):
            mode = (self.regs["MODER"] >> (2 * pin)) & 3
            if mode == 1:
                idr |= self.regs["ODR"] & (1 << pin)
            elif ((self.regs["PUPDR"] >> (2 * pin)) & 3) != 2:
                idr |= 1 << pin
        return idr

    def mode(self, pin: int) -> int:
        return (self.regs["MODER"] >> (2 * pin)) & 3

    def af(self, pin: int) -> int:
        reg = "AFRL" if pin < 8 else "AFRH"
        return (self.regs[reg] >> (4 * (pin & 7))) & 0xF


class Usart(Peripheral):
    """8N1 at BRR cycles a bit (oversampling by 16): a byte takes 10 * BRR cycles.

    TX: TDR -> shift register (TXE set again at once), the byte is on the wire when its
    stop bit ends (``on_tx_byte(byte, start_cycle)``), TC when the shift register runs empty.
    RX: ``receive(bytes, cycle)`` queues bytes a byte time apart; each sets RXNE (RDR read
    clears it); a byte arriving while RXNE is set is lost and sets ORE (RM0091 27.5.3).
    The interrupt line is RXNEIE & (RXNE | ORE) | TXEIE & TXE | TCIE & TC.
    """

    IMPLEMENTED = frozenset({"CR1", "CR2", "CR3", "BRR", "ISR", "ICR", "RDR", "TDR", "RQR",
                             "GTPR", "RTOR"})

    def __init__(self, mcu: Mcu, svd_name: str) -> None:
        self.on_tx_byte: Callable[[int, int], None] | None = None
        self.rx_queue: deque[int] = deque()
        super().__init__(mcu, svd_name)
        self.SVD_NAME = svd_name
        b = self.svd.registers["ISR"].fields
        self.TXE, self.TC, self.RXNE, self.ORE = (b["TXE"].mask, b["TC"].mask,
                                                  b["RXNE"].mask, b["ORE"].mask)
        c = self.svd.registers["CR1"].fields
        self.UE, self.TE, self.RE = c["UE"].mask, c["TE"].mask, c["RE"].mask
        self.TXEIE, self.TCIE, self.RXNEIE = c["TXEIE"].mask, c["TCIE"].mask, c["RXNEIE"].mask

    def reset(self) -> None:
        super().reset()
        self.tdr_full = False
        self.tdr = 0
        self.shifting = False
        self.gen = getattr(self, "gen", 0) + 1  # stale events of before the reset die
        self.rx_queue = deque()
        self.rx_gen = getattr(self, "rx_gen", 0) + 1
        self.rx_busy = False
        self.overruns = 0
        self.tx_bytes = 0

    def byte_cycles(self) -> int:
        return 10 * max(16, self.regs["BRR"] & 0xFFFF)

    def read_RDR(self) -> int:
        self.regs["ISR"] &= ~self.RXNE
        return self.regs["RDR"]

    def write_RDR(self, value: int) -> None:
        pass  # read-only

    def read_TDR(self) -> int:
        return self.tdr

    def write_ISR(self, value: int) -> None:
        pass  # read-only

    def read_ICR(self) -> int:
        return 0

    def write_ICR(self, value: int) -> None:
        f = self.svd.registers["ISR"].fields
        clear = 0
        for icr_name, isr_name in (("PECF", "PE"), ("FECF", "FE"), ("NCF", "NF"),
                                   ("ORECF", "ORE"), ("IDLECF", "IDLE"), ("TCCF", "TC")):
            if value & self.svd.registers["ICR"].fields[icr_name].mask:
                clear |= f[isr_name].mask
        self.regs["ISR"] &= ~clear

    def write_CR1(self, value: int) -> None:
        self.regs["CR1"] = value
        if value & self.UE:
            f = self.svd.registers["ISR"].fields
            ack = (f["TEACK"].mask if value & self.TE else 0) | (
                f["REACK"].mask if value & self.RE else 0)
            self.regs["ISR"] = (self.regs["ISR"] & ~(f["TEACK"].mask | f["REACK"].mask)) | ack
            if not self.shifting and not self.tdr_full:
                self.regs["ISR"] |= self.TXE

    def write_TDR(self, value: int) -> None:
        cr1 = self.regs["CR1"]
        if not (cr1 & self.UE and cr1 & self.TE):
            raise ImageError(f"{self.name}: TDR written with UE/TE off (the byte is lost)")
        self.tdr = value & 0xFF
        self.regs["ISR"] &= ~(self.TC | self.TXE)
        self.tdr_full = True
        if not self.shifting:
            self._start_shift()

    def _start_shift(self) -> None:
        byte = self.tdr
        self.tdr_full = False
        self.shifting = True
        self.regs["ISR"] |= self.TXE
        self.gen += 1
        gen = self.gen
        start = self.mcu.cycles
        self.mcu.at(start + self.byte_cycles(), lambda: self._shift_done(gen, byte, start))

    def _shift_done(self, gen: int, byte: int, start: int) -> None:
        if gen != self.gen:
            return
        self.shifting = False
        self.tx_bytes += 1
        if self.on_tx_byte is not None:
            self.on_tx_byte(byte, start)
        if self.tdr_full:
            self._start_shift()
        else:
            self.regs["ISR"] |= self.TC

    # ---- the line into RX
    def receive(self, data: bytes, cycle: int) -> None:
        """Bytes on the RX pin, the first one complete at ``cycle``, the rest a byte apart."""
        self.rx_queue.extend(data)
        if not self.rx_busy:
            self.rx_busy = True
            gen = self.rx_gen
            self.mcu.at(max(cycle, self.mcu.cycles), lambda: self._rx_byte(gen))

    def _rx_byte(self, gen: int) -> None:
        if gen != self.rx_gen or not self.rx_queue:
            self.rx_busy = False
            return
        byte = self.rx_queue.popleft()
        cr1 = self.regs["CR1"]
        if cr1 & self.UE and cr1 & self.RE:
            if self.regs["ISR"] & self.RXNE:
                self.regs["ISR"] |= self.ORE
                self.overruns += 1
            else:
                self.regs["RDR"] = byte
                self.regs["ISR"] |= self.RXNE
        if self.rx_queue:
            self.mcu.at(self.mcu.cycles + self.byte_cycles(), lambda: self._rx_byte(gen))
        else:
            self.rx_busy = False

    def irq_line(self) -> bool:
        isr, cr1 = self.regs["ISR"], self.regs["CR1"]
        return bool((cr1 & self.RXNEIE and isr & (self.RXNE | self.ORE))
                    or (cr1 & self.TXEIE and isr & self.TXE)
                    or (cr1 & self.TCIE and isr & self.TC))


class Adc(Peripheral):
    """Calibration (ADCAL clears after 83 ADC clocks), ADEN -> ADRDY, conversions of the
    selected channel: DR holds the newest sample of ``counts`` (the plant's thermistor
    divider as 12-bit counts), taken when software reads it in continuous mode."""

    SVD_NAME = "ADC"
    IMPLEMENTED = frozenset({"ISR", "IER", "CR", "CFGR1", "CFGR2", "SMPR", "TR", "CHSELR",
                             "DR", "CCR"})
    CAL_CYCLES = 83 * 4  # ADC clock = PCLK / 4

    def reset(self) -> None:
        super().reset()
        self.counts = 0
        self.cal_done = 0
        self.started = False
        self.conversions = 0

    def read_CR(self) -> int:
        cr = self.regs["CR"]
        if cr & self.bit("CR", "ADCAL") and self.mcu.cycles >= self.cal_done:
            cr &= ~self.bit("CR", "ADCAL")
            self.regs["CR"] = cr
        return cr

    def write_CR(self, value: int) -> None:
        cr = self.read_CR()
        if value & self.bit("CR", "ADCAL"):
            if cr & self.bit("CR", "ADEN"):
                raise ImageError("ADC: ADCAL set while ADEN is set (RM0091 13.4.1 forbids it)")
            self.cal_done = self.mcu.cycles + self.CAL_CYCLES
            cr |= self.bit("CR", "ADCAL")
        if value & self.bit("CR", "ADEN"):
            if not cr & self.bit("CR", "ADCAL"):
                cr |= self.bit("CR", "ADEN")
                self.regs["ISR"] |= self.bit("ISR", "ADRDY")
        if value & self.bit("CR", "ADDIS"):
            cr &= ~(self.bit("CR", "ADEN") | self.bit("CR", "ADSTART"))
            self.regs["ISR"] &= ~self.bit("ISR", "ADRDY")
            self.started = False
        if value & self.bit("CR", "ADSTART") and cr & self.bit("CR", "ADEN"):
            cr |= self.bit("CR", "ADSTART")
            self.started = True
        self.regs["CR"] = cr

    def write_ISR(self, value: int) -> None:
        self.regs["ISR"] &= ~value  # rc_w1

    def read_DR(self) -> int:
        if not self.started:
            return self.regs["DR"]
        if not self.regs["CFGR1"] & self.bit("CFGR1", "CONT"):
            self.started = False
            self.regs["CR"] &= ~self.bit("CR", "ADSTART")
        self.conversions += 1
        self.regs["DR"] = self.counts & 0xFFF
        return self.regs["DR"]


def MODELS(mcu: Mcu) -> list[Peripheral]:
    """Every peripheral of the chip the image may touch."""
    return [Rcc(mcu), FlashInterface(mcu), Syscfg(mcu), Gpio(mcu), Usart(mcu, "USART1"),
            Usart(mcu, "USART2"), Adc(mcu), Timer(mcu, "TIM2", 32), Timer(mcu, "TIM3", 16),
            Iwdg(mcu)]
