"""`make firmware`: the Cortex-M0 image, its layout, and budgets that really fail the build."""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from conftest import load_tool

ROOT = Path(__file__).resolve().parents[1]
ARM_GCC = shutil.which("arm-none-eabi-gcc")
needs_arm = pytest.mark.skipif(ARM_GCC is None, reason="arm-none-eabi-gcc not installed")


budgets = load_tool("check_budgets")
gen_version = load_tool("gen_version")
flash_beam = load_tool("flash_beam")


def make(build: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "--no-print-directory", "firmware", f"BUILD={build}", *args],
                          cwd=ROOT, capture_output=True, text=True)


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    """One private build of the image (the repository's build/ may be in use by make test)."""
    out = tmp_path_factory.mktemp("fwbuild")
    result = make(out)
    assert result.returncode == 0, result.stdout + result.stderr
    (out / "stdout.txt").write_text(result.stdout)
    return out


def report(build: Path) -> dict:
    return json.loads((build / "fw" / "budget.json").read_text())


def symbol(build: Path, name: str) -> int:
    out = subprocess.run(["arm-none-eabi-nm", str(build / "fw" / "robomat.elf")],
                         capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16)
    raise KeyError(name)


@needs_arm
def test_image_is_within_every_budget(build):
    r = report(build)
    assert r["problems"] == []
    # 24 KiB flash (issue 12's flash map), issue 3's 2 KiB static RAM and 1 KiB stack
    assert 0 < r["size"]["flash"] <= 24576
    assert r["size"]["flash"] == r["size"]["text"] + r["size"]["data"]
    # and the SRAM copy of the vector table, and 128 B for the symmetric IK (issue 13)
    assert 0 < r["size"]["ram"] <= 2048 + 0xC0 + 128
    assert 0 < r["analysis"]["stack"]["worst_bytes"] <= 1024
    assert r["analysis"]["float_helpers"] == []
    out = (build / "stdout.txt").read_text()
    assert re.search(r"flash \(text\+data\)\s+\d+\s+24576\s+32768", out)
    assert "worst-case stack" in out and "software divides linked" in out


@needs_arm
def test_flash_by_object_accounts_for_the_image(build):
    r = report(build)
    by_object = r["flash_by_object"]
    # symbols only: the padding between them (a few bytes per function) is nobody's
    assert 0.97 * r["size"]["flash"] <= sum(by_object.values()) <= r["size"]["flash"]
    assert list(by_object.values()) == sorted(by_object.values(), reverse=True)
    assert by_object["core/rm_ik.o"] > 1000 and by_object["board/startup.o"] >= 192
    assert "libgcc" in by_object  # __aeabi_lmul at least
    out = (build / "stdout.txt").read_text()
    assert re.search(r"flash by object, linked: rm_\w+ \d+, ", out)


@needs_arm
def test_stack_analysis_follows_main_and_the_hal_pointers(build):
    levels = report(build)["analysis"]["stack"]["levels"]
    thread = [step.split(" ")[0] for step in levels["thread"]["path"]]
    assert thread[:2] == ["Reset_Handler", "main"]
    # The node calls the HAL through pointers: those targets must be in the graph.
    taken = set(report(build)["analysis"]["address_taken"])
    assert {"board_uart_write", "board_pwm_set", "board_now_us", "board_adc_read"} <= taken
    assert levels["irq"]["bytes"] >= budgets.EXCEPTION_FRAME_BYTES + 8
    total = sum(level["bytes"] for level in levels.values())
    assert report(build)["analysis"]["stack"]["worst_bytes"] == total


@needs_arm
def test_binary_layout_vectors_and_version_record(build):
    """The application at 0x08001000 behind the chain bootloader (docs/board.md, flash
    map): its vectors, its version record at 0x080010C0; robomat.bin is the whole flash."""
    image = (build / "fw" / "robomat-app.bin").read_bytes()
    assert len(image) == report(build)["size"]["flash"]
    words = struct.unpack_from("<48I", image, 0)
    assert words[0] == 0x20000000 + 6 * 1024 - 8  # initial SP: below the boot mailbox
    assert words[1] == symbol(build, "Reset_Handler") | 1
    assert words[16 + 27] == symbol(build, "USART1_IRQHandler") | 1
    assert words[16 + 28] == symbol(build, "USART2_IRQHandler") | 1
    assert words[15] == symbol(build, "SysTick_Handler") | 1
    magic, version, build_id, board = struct.unpack_from("<4I", image, 0xC0)
    header = (build / "gen" / "rm_version.h").read_text()
    expect_id = int(re.search(r"#define RM_FW_BUILD_ID 0x([0-9A-F]{8})", header).group(1), 16)
    major, minor, patch = gen_version.version()
    assert magic == gen_version.INFO_MAGIC and image[0xC0:0xC4] == b"RMFW"
    assert version == (major << 16) | (minor << 8) | patch
    assert build_id == expect_id == gen_version.build_id()
    assert image[0xCC:0xD0] == b"F042"
    assert symbol(build, "rm_fw_info") == 0x080010C0
    whole = (build / "fw" / "robomat.bin").read_bytes()
    boot = (build / "fw" / "boot.bin").read_bytes()
    assert whole == boot + b"\xff" * (0x1000 - len(boot)) + image
    # The flasher reads the same record before it flashes.
    info = flash_beam.image_info(build / "fw" / "robomat.bin")
    assert info == f"robomat {major}.{minor}.{patch} build 0x{expect_id:08x}"


@needs_arm
def test_every_core_function_is_measured_too(build):
    """The placeholder node reaches little of the core: the no-gc link bounds the rest."""
    r = report(build)
    core_all = r["core_all"]
    core_objects = [k for k in r["objects"] if k.startswith("core/")]
    assert core_all["size"]["flash"] > r["size"]["flash"]
    assert core_all["size"]["flash"] >= sum(r["objects"][k]["text"] for k in core_objects)
    if len(core_objects) > 1:
        assert core_all["deepest"] and core_all["deepest"][0]["bytes"] > 0


@needs_arm
def test_tight_budgets_fail_the_build(build):
    result = make(build, "FW_FLASH_BUDGET=1024", "FW_STACK_BUDGET=64", "FW_RAM_BUDGET=100")
    assert result.returncode != 0
    assert "exceeds the budget of 1024 B" in result.stdout
    assert "worst-case stack" in result.stdout and "budget of 64 B" in result.stdout
    assert "static RAM" in result.stdout and "budget of 100 B" in result.stdout


@needs_arm
def test_a_float_anywhere_fails_the_link(build, tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(build, copy)
    extra = tmp_path / "uses_float.c"
    extra.write_text("int rm_test_scale(int x);\n"
                     "int rm_test_scale(int x) { return (int)((float)x * 1.5f); }\n")
    result = make(copy, f"FW_EXTRA_SRCS={extra}")
    assert result.returncode != 0
    assert "float helper (__aeabi_f*) linked" in result.stderr


@needs_arm
def test_flash_map_calibration_pages_at_their_final_addresses(build):
    # docs/board.md's flash map: two 1 KiB pages after the application's 24 KiB slot
    assert symbol(build, "__rm_calib_page0") == 0x08007000
    assert symbol(build, "__rm_calib_page1") == 0x08007400
    image = (build / "fw" / "robomat.bin").read_bytes()  # the bootloader's 4 KiB, then the app
    assert 0x08000000 + len(image) <= 0x08007000


@needs_arm
def test_an_image_that_grows_into_the_calibration_pages_fails_the_link(build, tmp_path):
    copy = tmp_path / "b"
    shutil.copytree(build, copy)
    extra = tmp_path / "big_table.c"
    # 12 KiB of constants on top of the ~17 KiB image: past 0x08007000
    extra.write_text("#include <stdint.h>\n"
                     "extern const uint32_t rm_test_big[3072];\n"
                     "const uint32_t rm_test_big[3072] = {1};\n")
    result = make(copy, f"FW_EXTRA_SRCS={extra}", "FW_FLASH_BUDGET=32768",
                  "FW_LDFLAGS_EXTRA=-Wl,--undefined=rm_test_big")
    assert result.returncode != 0
    assert "region `APP' overflowed" in result.stderr


@needs_arm
def test_missing_toolchain_names_the_packages(tmp_path):
    result = make(tmp_path, "ARM_PREFIX=/nonexistent/arm-none-eabi-")
    assert result.returncode != 0
    assert "gcc-arm-none-eabi libnewlib-arm-none-eabi" in result.stderr


@needs_arm
@pytest.mark.skipif(shutil.which("qemu-arm") is None, reason="qemu-arm (qemu-user) missing")
def test_thumb_c_tests_run_under_qemu_and_failures_count(build, tmp_path):
    passing = tmp_path / "test_ok.c"
    passing.write_text('#include <stdio.h>\n#include <stdint.h>\n#include "rm_fix.h"\n'
                       "int main(void)\n{\n"
                       "    volatile int64_t big = 123456789012;\n"
                       "    volatile int32_t seven = 7;\n"
                       "    printf(\"q16 %ld div %ld\\n\", (long)rm_mul_q16(3 << 16, 1 << 15),\n"
                       "           (long)(big / seven % 1000));\n"
                       "    return rm_mul_q16(3 << 16, 1 << 15) == 98304 ? 0 : 1;\n}\n")
    failing = tmp_path / "test_bad.c"
    failing.write_text("int main(void)\n{\n    return 3;\n}\n")
    result = subprocess.run(["make", "--no-print-directory", "fw-qemu-test", f"BUILD={build}",
                             f"FW_CTESTS={passing} {failing}"], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode != 0
    assert "q16 98304 div 144" in result.stdout  # 123456789012 / 7 = 17636684144 (libgcc)
    assert "test_ok.elf ok" in result.stdout
    assert "test_bad.elf FAILED (exit 3)" in result.stderr


# ---- the call-graph analysis on hand-written disassembly --------------------------------

SYMBOLS = {"FUNC": [(0x100, "a"), (0x110, "b"), (0x120, "c"), (0x130, "__aeabi_uidiv"),
                    (0x140, "d")], "OBJECT": [], "NOTYPE": []}


def disasm(body: str) -> dict:
    return budgets.parse_disassembly(body, SYMBOLS)


def test_frames_calls_tail_calls_and_indirect_sites():
    funcs = disasm("""
00000100 <a>:
 100:\tb5f0      \tpush\t{r4, r5, r6, r7, lr}
 102:\tb085      \tsub\tsp, #20
 104:\tf7ff fdf6 \tbl\t110 <b>
 108:\t4798      \tblx\tr3
 10a:\tbdf0      \tpop\t{r4, r5, r6, r7, pc}
00000110 <b>:
 110:\tb510      \tpush\t{r4, lr}
 112:\td001      \tbeq.n\t118 <b+0x8>
 114:\te004      \tb.n\t120 <c>
 118:\tbd10      \tpop\t{r4, pc}
00000120 <c>:
 120:\t4770      \tbx\tlr
""")
    assert funcs[0x100].frame == 40
    assert funcs[0x100].calls == {0x110}
    assert funcs[0x100].indirect_sites == [0x108]
    assert funcs[0x110].frame == 8 and funcs[0x110].calls == {0x120}  # tail call, not +0x8
    assert funcs[0x120].frame == 0 and funcs[0x120].indirect_sites == []
    depth, path = budgets.worst_stack(funcs, 0x100, indirect={0x120})
    assert (depth, path) == (48, [0x100, 0x110, 0x120])


def test_indirect_calls_reach_the_deepest_address_taken_function():
    funcs = disasm("""
00000100 <a>:
 100:\tb510      \tpush\t{r4, lr}
 102:\t4798      \tblx\tr3
00000110 <b>:
 110:\tb5f0      \tpush\t{r4, r5, r6, r7, lr}
 112:\tb0a0      \tsub\tsp, #128
00000120 <c>:
 120:\tb510      \tpush\t{r4, lr}
""")
    assert budgets.worst_stack(funcs, 0x100, indirect={0x110, 0x120})[0] == 8 + 148
    assert budgets.worst_stack(funcs, 0x100, indirect={0x120})[0] == 16


def test_recursion_and_dynamic_frames_are_refused():
    funcs = disasm("""
00000100 <a>:
 100:\tf7ff fdf6 \tbl\t110 <b>
00000110 <b>:
 110:\tf7ff fdf6 \tbl\t100 <a>
00000140 <d>:
 140:\t466d      \tmov\tsp, r5
""")
    with pytest.raises(budgets.BudgetError, match="recursion.*a -> b -> a"):
        budgets.worst_stack(funcs, 0x100, indirect=set())
    with pytest.raises(budgets.BudgetError, match="d: dynamic"):
        budgets.worst_stack(funcs, 0x140, indirect=set())


def test_su_frames_override_and_divide_callers_are_named():
    funcs = disasm("""
00000100 <a>:
 100:\tf7ff fdf6 \tbl\t130 <__aeabi_uidiv>
00000130 <__aeabi_uidiv>:
 130:\tb510      \tpush\t{r4, lr}
""")
    su = budgets.parse_su("rm_x.c:12:9:a\t24\tstatic\nrm_x.c:30:9:zz\t8\tdynamic\n")
    assert su["a"] == (24, False, "rm_x.c") and su["zz"][1] is True
    budgets.apply_su(funcs, su)
    assert funcs[0x100].frame == 24 and funcs[0x100].source == "rm_x.c"
    assert funcs[0x130].frame == 8 and funcs[0x130].frame_source == "disassembly"

    def is_helper(fn):
        return not fn.source and fn.name.startswith("__")

    assert budgets.callers_of(funcs, 0x130, is_helper) == ["a (rm_x.c)"]
    assert budgets.DIVIDE_HELPER.match("__aeabi_uldivmod")
    assert budgets.FLOAT_HELPER.match("__aeabi_i2f") and budgets.FLOAT_HELPER.match("__muldf3")
    assert not budgets.FLOAT_HELPER.match("__aeabi_lmul")
    assert not budgets.FLOAT_HELPER.match("__aeabi_uidiv")


def test_address_taken_ignores_the_vector_table():
    funcs = disasm("00000100 <a>:\n 100:\t4770      \tbx\tlr\n"
                   "00000110 <b>:\n 110:\t4770      \tbx\tlr\n")
    image = bytearray(48 * 4 + 8)
    struct.pack_into("<I", image, 4, 0x101)          # reset vector -> a: not "taken"
    struct.pack_into("<I", image, 48 * 4, 0x111)     # a literal pool word -> b
    struct.pack_into("<I", image, 48 * 4 + 4, 0x110)  # even: data, not a Thumb pointer
    assert budgets.address_taken(bytes(image), funcs, 0) == {0x110}
