"""The image engine: build/fw/robomat.elf on N emulated STM32F042s (robomat.sim.image).

What only the image shows: its IK gives the host engine's curvatures bit for bit (the
bytes really run: a corrupted window solve does not), a hung main loop loses its heater
within the SysTick deadline and the IWDG resets the chip, its neighbours report the reset,
and the stack stays within make firmware's static bound. The n = 10 comparisons over
configurations a-j are in ``robomat bench sim``; these run in seconds.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from elftools.elf.elffile import ELFFile

from robomat import kinematics as kin
from robomat.paths import build_dir
from robomat.sim import Chain, solve
from robomat.sim.image import ImageChain, ensure_firmware
from robomat.sim.image.elf import with_image_crc
from robomat.sim.image.mcu import Mcu
from robomat.sim.image.peripherals import UnimplementedRegister

LENGTH = 0.05
NEIGHBOUR_RESET = 9
TABLE_POS = [(25.0, 0.5), (40.0, 5.0), (55.0, 12.0)]
BOARD_DEADLINE_US = 100_000   # RM_BOARD_HEATER_DEADLINE_US (board.h)
SYSTICK_PERIOD_US = 10_000    # RM_BOARD_SYSTICK_HZ = 100


@pytest.fixture(scope="module")
def firmware():
    return ensure_firmware()


def goal_of(kappa, tau):
    return kin.tip_pose(np.asarray(kappa), np.asarray(tau), LENGTH)


def test_three_node_ik_equals_the_host_engine_bit_for_bit(firmware):
    goals = [(goal_of([3.0, -2.0, 4.0], [0.0, 0.0, 0.0]), True),
             (goal_of([2.0, 3.0, -1.5], [0.3, -0.4, 0.2]), False)]
    host, image = Chain(3, length_m=LENGTH), ImageChain(3, length_m=LENGTH, firmware=firmware)
    assert host.beam.enumerate() == image.beam.enumerate() == 3
    for goal, planar in goals:
        a, b = solve(host, goal, planar=planar), solve(image, goal, planar=planar)
        assert a.converged and b.converged
        assert (a.sweeps, a.status) == (b.sweeps, b.status)
        np.testing.assert_array_equal(a.kappa, b.kappa)
        np.testing.assert_array_equal(a.tau, b.tau)
    # the image really computed: every node executed its share, node 0 the most
    assert np.all(image.executed_cycles() > 100_000)
    assert image.engine == "image" and image.build_id == image.image.build_id != 0


def test_a_corrupted_window_solve_changes_the_answer_or_faults(firmware, tmp_path):
    """Four instructions of solve_window become NOPs: the image is what runs. (The middle of
    the function first; should a future build put harmless code there, two more places.)"""
    data = firmware.read_bytes()
    with firmware.open("rb") as fh:
        elf = ELFFile(fh)
        sym = elf.get_section_by_name(".symtab").get_symbol_by_name("solve_window")[0]
        addr, size = sym["st_value"] & ~1, sym["st_size"]
        text = elf.get_section_by_name(".text")
        offsets = [text["sh_offset"] + (addr + size * k // 8 - text["sh_addr"]) & ~1
                   for k in (4, 3, 5)]
    goal = goal_of([3.0, -2.0, 4.0], [0.0] * 3)
    good = ImageChain(3, length_m=LENGTH, firmware=firmware)
    good.beam.enumerate()
    ref = solve(good, goal, planar=True)
    outcomes = []
    for k, off in enumerate(offsets):
        bad = bytearray(data)
        bad[off:off + 8] = struct.pack("<4H", *([0xBF00] * 4))
        path = tmp_path / f"corrupt{k}.elf"
        path.write_bytes(with_image_crc(bytes(bad)))  # or the bootloader would not start it
        chain = ImageChain(3, length_m=LENGTH, firmware=path)
        chain.beam.enumerate()
        try:
            res = solve(chain, goal, planar=True, timeout_s=3.0)
        except Exception as exc:  # noqa: BLE001 - a hang or a fault is an accepted outcome
            outcomes.append(f"no answer: {exc}")
        else:
            same = np.array_equal(res.kappa, ref.kappa) and res.sweeps == ref.sweeps
            outcomes.append("same" if same else "different")
        if outcomes[-1] != "same" or any(m.faults for m in chain.mcus):
            return
    pytest.fail(f"three corrupted window solves gave the right answer: {outcomes}")


def heating_chain(n: int, firmware) -> ImageChain:
    chain = ImageChain(n, length_m=LENGTH, firmware=firmware)
    assert chain.beam.enumerate() == n
    for i in range(n):
        chain.beam.calib_upload(i, "positive", TABLE_POS)
    chain.beam.set_setpoint(0xFFFF, "kappa", 5.0)
    chain.beam.shape_phase("positive")
    chain.run(0.6)
    assert np.all(chain.duties() > 0)
    return chain


def test_a_hung_main_loop_loses_its_heater_then_the_watchdog_resets_it(firmware):
    chain = heating_chain(3, firmware)
    hung_at_us = chain.now_us
    chain.hang(1)
    off_at_us = None
    while chain.now_us < hung_at_us + 300_000:
        chain.run(0.001)
        if off_at_us is None and chain.duties()[1] == 0.0:
            off_at_us = chain.now_us
    assert off_at_us is not None
    # the deadline, checked by SysTick every 10 ms
    assert BOARD_DEADLINE_US <= off_at_us - hung_at_us <= BOARD_DEADLINE_US \
        + SYSTICK_PERIOD_US + 1000
    assert chain.duties()[0] > 0 and chain.duties()[2] > 0  # the others keep heating
    assert chain.mcus[1].watchdog_resets == 0
    chain.run(1.5)
    mcu = chain.mcus[1]
    assert mcu.watchdog_resets == 1
    # IWDG: LSI 40 kHz / 64, reload 312 -> 0.4992 s after the last refresh (before the hang)
    assert mcu.rcc.regs["CSR"] & mcu.rcc.bit("CSR", "IWDGRSTF") == 0  # the board cleared it
    board = chain.image.layout("rm_board_t")[("reset_by_watchdog",)]
    assert mcu.uc.mem_read(chain.image.symbol("board_state") + board.offset, 1)[0] == 1
    assert chain.nodes[1].index == 0xFFFF  # it forgot everything (read from its SRAM)
    resets = {(f.node, f.code, f.value) for f in chain.beam.fault_reports}
    assert (0, NEIGHBOUR_RESET, 1) in resets or (2, NEIGHBOUR_RESET, 1) in resets
    assert chain.duties()[1] == 0.0
    assert chain.beam.enumerate() == 3  # and the chain recovers


def test_stack_high_water_is_within_the_static_bound(firmware):
    chain = ImageChain(2, length_m=LENGTH, firmware=firmware)
    chain.beam.enumerate()
    for i in range(2):
        chain.beam.calib_upload(i, "positive", TABLE_POS)
    solve(chain, goal_of([3.0, -2.0], [0.0, 0.0]), planar=True)
    budget = json.loads((build_dir() / "fw" / "budget.json").read_text())
    static = budget["analysis"]["stack"]
    used = chain.stack_high_water_bytes()
    # the IK's call chain is the thread's deepest path: the measured use reaches it
    assert static["levels"]["thread"]["bytes"] <= max(used) <= static["worst_bytes"]


def _load_from(mcu: Mcu, address: int) -> None:
    """Execute `ldr r1, [pc, #4]; ldr r0, [r1]; b .` from SRAM (the stack's far end)."""
    from unicorn import arm_const as A

    at = mcu.stack_bottom
    code = bytes.fromhex("01490868fee700bf") + struct.pack("<I", address)
    mcu.uc.mem_write(at, code)
    mcu.uc.reg_write(A.UC_ARM_REG_PC, at)
    mcu.run_until(mcu.cycles + 200)


def test_an_unimplemented_register_is_an_error_naming_it(firmware):
    mcu = Mcu(ImageChain(1, firmware=firmware, boot=False).image)
    with pytest.raises(UnimplementedRegister, match=r"TIM2\.DCR \(0x40000048\)"):
        _load_from(mcu, 0x40000048)
    mcu = Mcu(mcu.image)
    with pytest.raises(UnimplementedRegister, match=r"CRC at 0x40023000"):
        _load_from(mcu, 0x40023000)
    mcu = Mcu(mcu.image)
    _load_from(mcu, 0x40000024)  # TIM2.CNT is implemented: no error
    assert mcu.faults == []


def test_flash_page_erase_and_half_word_programming(firmware):
    mcu = Mcu(ImageChain(1, firmware=firmware, boot=False).image)
    fl = mcu.flash

    def off(reg: str) -> int:
        return fl.svd.registers[reg].offset

    page = 0x08007C00  # the last 1 KiB page
    assert fl.regs["CR"] & fl.bit("CR", "LOCK")
    fl.write(off("AR"), 4, page)  # AR while locked: stored (only CR is locked)
    with pytest.raises(Exception, match="without FLASH_CR.PG"):
        fl.program(page, 2, 0x1234)
    fl.write(off("KEYR"), 4, 0x45670123)
    fl.write(off("KEYR"), 4, 0xCDEF89AB)
    assert not fl.regs["CR"] & fl.bit("CR", "LOCK")
    fl.write(off("CR"), 4, fl.bit("CR", "PER"))
    fl.write(off("CR"), 4, fl.bit("CR", "PER") | fl.bit("CR", "STRT"))
    assert mcu.flash_read(page, 4) == b"\xff" * 4 and fl.regs["SR"] & fl.bit("SR", "EOP")
    fl.write(off("CR"), 4, fl.bit("CR", "PG"))
    fl.program(page, 2, 0xBEEF)
    assert mcu.flash_read(page, 2) == b"\xef\xbe"
    fl.program(page, 2, 0x1111)  # not erased: PGERR, the half-word keeps its value
    assert fl.regs["SR"] & fl.bit("SR", "PGERR")


def test_the_same_arguments_repeat_the_run_byte_for_byte(firmware):
    """Time comes from executed code only: two runs agree in every byte and cycle."""
    runs = []
    for _ in range(2):
        chain = ImageChain(2, seed=5, length_m=LENGTH, firmware=firmware)
        chain.beam.enumerate()
        chain.beam.ping(1)
        runs.append((chain.digest(), chain.now_us, chain.executed_cycles().tolist()))
    assert runs[0] == runs[1]
    assert runs[0][2][0] > 0
