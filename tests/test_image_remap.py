"""SYSCFG's memory remap on the image engine (issue 15's chain bootloader needs it).

The Cortex-M0 has no VTOR: an application behind a bootloader copies its vector table to
SRAM and sets SYSCFG_CFGR1.MEM_MODE = 11, which aliases SRAM at 0x00000000, where the core
fetches its vectors. A few-line image built here with arm-none-eabi-gcc does exactly that
and then takes SysTick exceptions: they must go through the SRAM copy, not flash.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from robomat.paths import build_dir
from robomat.sim.image import clock
from robomat.sim.image.elf import load_image
from robomat.sim.image.mcu import Mcu
from robomat.sim.image.peripherals import ImageError

SRAM_HITS, FLASH_HITS, ALIAS_READ = 0x20000100, 0x20000104, 0x20000108
CYCLES_PER_MS = 48_000
SYSTICK_RELOAD = 47_999  # 1 ms at 48 MHz

# Thumb (ARMv6-M). The flash table's SysTick vector counts at FLASH_HITS, the SRAM copy's
# at SRAM_HITS; reset copies the SRAM table, reads its SysTick entry back through the
# alias into ALIAS_READ, starts SysTick and sleeps.
SOURCE = f"""
    .syntax unified
    .cpu cortex-m0
    .thumb
    .text
    .global _start
vectors:
    .word 0x20001800, _start
    .rept 13
    .word dead
    .endr
    .word flash_systick
_start = reset
    .thumb_func
reset:
    ldr r0, =sram_table
    ldr r1, =0x20000000
    movs r2, #64
1:  ldr r3, [r0]
    str r3, [r1]
    adds r0, #4
    adds r1, #4
    subs r2, #4
    bne 1b
    ldr r0, =0x40010000      @ SYSCFG_CFGR1
    ldr r1, [r0]
    movs r2, #MEM_MODE
    orrs r1, r2
    str r1, [r0]
    movs r0, #60             @ the SysTick vector, through the alias at 0x00000000
    ldr r1, [r0]
    ldr r0, ={ALIAS_READ:#x}
    str r1, [r0]
    ldr r0, =0xE000E010      @ SysTick: 1 ms, processor clock, interrupt
    ldr r1, ={SYSTICK_RELOAD}
    str r1, [r0, #4]
    movs r1, #0
    str r1, [r0, #8]
    movs r1, #7
    str r1, [r0]
2:  wfi
    b 2b
    .thumb_func
sram_systick:
    ldr r0, ={SRAM_HITS:#x}
    b count
    .thumb_func
flash_systick:
    ldr r0, ={FLASH_HITS:#x}
count:
    ldr r1, [r0]
    adds r1, #1
    str r1, [r0]
    bx lr
    .thumb_func
dead:
    b dead
    .align 2
sram_table:
    .word 0x20001800, reset
    .rept 13
    .word dead
    .endr
    .word sram_systick
    .ltorg
    .global _ebss, _estack
    .set _ebss, 0x20000200
    .set _estack, 0x20001800
"""


def build(mem_mode: int) -> Path:
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        pytest.skip("arm-none-eabi-gcc is not installed")
    out = build_dir() / "image-tests"
    out.mkdir(parents=True, exist_ok=True)
    src = out / f"remap{mem_mode}.S"
    elf = out / f"remap{mem_mode}.elf"
    src.write_text(SOURCE.replace("MEM_MODE", str(mem_mode)))
    subprocess.run([gcc, "-mcpu=cortex-m0", "-mthumb", "-nostdlib", "-Wl,-Ttext=0x08000000",
                    "-o", str(elf), str(src)], check=True, capture_output=True)
    return elf


def u32(mcu: Mcu, address: int) -> int:
    return mcu.read_u32(address)


@pytest.fixture(params=["native", "python"])
def engine(request, monkeypatch):
    if request.param == "python":
        monkeypatch.setattr(clock, "native_available", lambda: False)
    elif not clock.native_available():
        pytest.skip("no C compiler for the native wake")
    return request.param


def test_sram_remap_takes_systick_through_the_sram_table(engine):
    image = load_image(build(3))
    mcu = Mcu(image)
    assert mcu.native == (engine == "native")
    mcu.run_until(10 * CYCLES_PER_MS + 5_000)
    sram_handler = image.symbol("sram_systick")
    assert u32(mcu, ALIAS_READ) == sram_handler  # the alias reads SRAM (thumb bit set)
    assert u32(mcu, ALIAS_READ) != u32(mcu, mcu.FLASH_BASE + 60)
    assert u32(mcu, SRAM_HITS) == 10 and u32(mcu, FLASH_HITS) == 0
    assert mcu.exceptions_taken == 10 and not mcu.faults
    assert mcu.syscfg.mem_mode() == 3


def test_main_flash_at_zero_uses_the_flash_table(engine):
    image = load_image(build(0))
    mcu = Mcu(image)
    mcu.run_until(10 * CYCLES_PER_MS + 5_000)
    assert u32(mcu, ALIAS_READ) == image.symbol("flash_systick")
    assert u32(mcu, FLASH_HITS) == 10 and u32(mcu, SRAM_HITS) == 0


def test_the_remap_switches_at_run_time_and_a_reset_restores_flash(engine):
    mcu = Mcu(load_image(build(3)))
    mcu.run_until(5 * CYCLES_PER_MS + 5_000)
    assert (u32(mcu, SRAM_HITS), u32(mcu, FLASH_HITS)) == (5, 0)
    mcu.syscfg.write(0, 4, 0)  # MEM_MODE 00 (as a debugger would): main flash again
    mcu.run_until(8 * CYCLES_PER_MS + 5_000)
    assert (u32(mcu, SRAM_HITS), u32(mcu, FLASH_HITS)) == (5, 3)
    mcu.pin_reset()  # boots from flash, remaps again; SRAM keeps its counters
    mcu.run_until(mcu.cycles + 2 * CYCLES_PER_MS + 1_000)
    assert u32(mcu, SRAM_HITS) == 7 and mcu.syscfg.mem_mode() == 3


def test_system_memory_at_zero_is_an_error_naming_it(engine):
    mcu = Mcu(load_image(build(1)))
    with pytest.raises(ImageError, match="MEM_MODE = 01.*system memory|system memory"):
        mcu.run_until(2 * CYCLES_PER_MS)
