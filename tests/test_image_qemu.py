"""The fixed-point IK as the M0 runs it (Thumb, -Os, libgcc under qemu-arm) against the
host library, bit for bit: tests/c/test_ik_equiv.c prints 24 pseudo-random cases (goal,
start values, window, planar or 3-D) and every output of rm_ik_chain_solve; the same inputs
go through the cffi library here."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from robomat._native import load
from robomat.paths import ROOT, build_dir

ELF = build_dir() / "fw" / "qemu" / "test_ik_equiv.elf"
LENGTH_Q30 = int(0.05 * (1 << 30))


def _qemu_cases() -> list[dict[str, list[int]]]:
    if shutil.which("qemu-arm") is None or shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("qemu-arm or arm-none-eabi-gcc missing (make deps installs them)")
    subprocess.run(["make", "-C", str(ROOT), "--no-print-directory",
                    str(ELF.relative_to(ROOT))], check=True, capture_output=True)
    out = subprocess.run(["qemu-arm", str(ELF)], check=True, capture_output=True,
                         text=True, timeout=120).stdout
    cases = []
    for line in out.splitlines():
        words = line.split()
        marks = {w: k for k, w in enumerate(words) if not w.lstrip("-").isdigit()}
        num = [int(w) if w.lstrip("-").isdigit() else 0 for w in words]

        def span(a: str, b: str | None, num: list[int] = num,
                 marks: dict[str, int] = marks) -> list[int]:
            return num[marks[a] + 1:marks[b] if b else len(num)]
        cases.append({"head": [num[marks["n"] + 1], num[marks["window"] + 1],
                               num[marks["flags"] + 1]],
                      "goal": span("goal", "start"), "start": span("start", "result"),
                      "result": span("result", "values"), "values": span("values", None)})
    return cases


def test_qemu_ik_equals_the_host_library_bit_for_bit():
    cases = _qemu_cases()
    assert len(cases) == 24
    mod = load()
    ffi, lib = mod.ffi, mod.lib
    opts = ffi.new("rm_ik_options_t *")
    lib.rm_ik_options_default(opts)
    planar = symmetric = 0
    for case in cases:
        n, window, flags = case["head"]
        planar += flags & 1
        symmetric += bool(flags & lib.RM_IK_FLAG_SYMMETRIC)
        buf = ffi.new("uint8_t[]", lib.rm_ik_node_size() * n)
        nodes = ffi.cast("rm_ik_node_t *", buf)
        pair = ffi.new("rm_ik_pair_t *")
        for i in range(n):
            pair.kappa_q16, pair.tau_q16 = case["start"][2 * i:2 * i + 2]
            assert lib.rm_ik_node_init(lib.rm_ik_node_at(nodes, i), i, n, window, LENGTH_Q30,
                                       pair[0], opts) == 0
        goal = ffi.new("rm_ik_goal_msg_t *")
        goal.quat_q30 = case["goal"][:4]
        goal.position_q16 = case["goal"][4:7]
        goal.flags = flags
        res = ffi.new("rm_ik_chain_result_t *")
        assert lib.rm_ik_chain_solve(nodes, n, goal, 100, ffi.NULL, res) == 0
        assert [res.sweeps, res.local_solves, res.messages, res.error_q24, res.converged,
                res.stalled] == case["result"]
        values = []
        for i in range(n):
            v = lib.rm_ik_node_value(lib.rm_ik_node_at(nodes, i))
            values += [v.kappa_q16, v.tau_q16]
        assert values == case["values"]
    assert 0 < planar < len(cases)  # both planar and 3-D goals were exercised
    assert symmetric == len(cases) // 2  # and both schedules
