"""Bad input never gives a traceback or an endless run (issue 9, requirements 4 and 5).

For every option of every subcommand, hypothesis draws bad values (out of range, zero,
negative, inf, nan, huge, malformed, wrong paths) and runs the CLI in process: exit
status 2, one line on stderr naming the option, no traceback. What a bad value would have
reached if it had been accepted (the solver, the simulation, the calibration, a port) is
replaced by a tripwire, so an accepted value fails the test at once instead of running.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import string
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robomat import validate as v
from robomat.cli import main
from robomat.console import Console, run_commands
from robomat.hardware.beam import Beam
from robomat.sim import Chain
from robomat.sim.ptybridge import PtyBridge, StreamEndpoint

PORT = "/dev/robomat-no-such-port"


class Reached(Exception):
    """A bad value got past validation to where the work starts."""


def tripwire(what: str) -> Any:
    def trip(*args: Any, **kwargs: Any) -> Any:
        raise Reached(f"{what} was reached: the value was accepted")
    return trip


@pytest.fixture
def guarded(monkeypatch: pytest.MonkeyPatch, tmp_path_factory: pytest.TempPathFactory
            ) -> Path:
    """Tripwires on every place real work starts; returns a folder for path values."""
    import robomat.bench.quality
    import robomat.bench.scaling
    import robomat.bench.sim
    import robomat.commands.console
    import robomat.commands.ik
    import robomat.commands.servo
    import robomat.sim.calibration
    import robomat.sim.serve
    import robomat.sim.shape

    monkeypatch.setattr(robomat.commands.ik.ik, "solve", tripwire("ik.solve"))
    monkeypatch.setattr(robomat.sim.shape, "BeamSim", tripwire("BeamSim"))
    monkeypatch.setattr(robomat.sim.serve, "serve_pty", tripwire("serve_pty"))
    monkeypatch.setattr(robomat.sim.calibration, "calibrate", tripwire("calibrate"))
    monkeypatch.setattr(robomat.commands.console, "Beam", tripwire("opening the beam's port"))
    monkeypatch.setattr(robomat.commands.servo, "Rx64Bus", tripwire("opening the servo port"))
    monkeypatch.setattr(robomat.bench.quality, "measure", tripwire("bench quality"))
    monkeypatch.setattr(robomat.bench.scaling, "measure", tripwire("bench scaling"))
    monkeypatch.setattr(robomat.bench.sim, "_ik_trial", tripwire("bench sim"))
    folder = tmp_path_factory.getbasetemp() / "paths"
    folder.mkdir(exist_ok=True)
    (folder / "a-file.txt").write_text("x")
    (folder / "a-dir").mkdir(exist_ok=True)
    return folder


# --------------------------------------------------------------------- bad values

#: Malformed numbers (none starts with '-', so argparse never mistakes one for an option).
GARBAGE = ["", "abc", "1..2", "0x10", "1,5", "1e", "None", "true", "1 2", "5m", "½"]


def bad_int(lo: int, hi: int) -> st.SearchStrategy[str]:
    return st.one_of(st.integers(max_value=lo - 1), st.integers(min_value=hi + 1),
                     st.integers(min_value=10**18, max_value=10**40),
                     st.sampled_from(["1.5", "inf", "nan", "-inf", "1e3", f"{lo}.0"] + GARBAGE),
                     ).map(str)


def bad_float(lo: float | None, hi: float | None, lo_open: bool = False,
              hi_open: bool = False) -> st.SearchStrategy[str]:
    finite: dict[str, Any] = {"allow_nan": False, "allow_infinity": False}
    parts: list[st.SearchStrategy[Any]] = [
        st.sampled_from(["inf", "-inf", "nan", "NaN", "1e999", "-1e999"] + GARBAGE)]
    if lo is not None:
        parts.append(st.floats(max_value=lo, **finite).filter(
            lambda x: x <= lo if lo_open else x < lo))
    if hi is not None:
        parts.append(st.floats(min_value=hi, **finite).filter(
            lambda x: x >= hi if hi_open else x > hi))
    return st.one_of(parts).map(str)


def bad_choice(allowed: list[str]) -> st.SearchStrategy[str]:
    """Words that are none of ``allowed``, in any case (the console lower-cases some)."""
    lowered = [a.lower() for a in allowed]
    return st.text(string.ascii_letters + string.digits + "-_", max_size=8).filter(
        lambda s: s.lower() not in lowered)


def word(values: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
    """One console word: not empty, no blank (those would change the argument count)."""
    return values.filter(lambda s: s.strip() != "" and " " not in s)


#: Path values: {D} is a folder of the test (holding a-file.txt and a-dir/).
BAD_OUTPUT = ["", "{D}/a-dir", "{D}/a-file.txt/out.png", "{D}/new/", "{D}/x\0y.png",
              "{D}/a-file.txt/deeper/out.png"]
BAD_IMAGE = BAD_OUTPUT + ["{D}/plot.txt", "{D}/plot.png.bak", "{D}/plot"]
BAD_INPUT = ["", "{D}/missing.json", "{D}/a-dir", "{D}/a-file.txt/x", "{D}/x\0y.json"]
BAD_DIR = ["", "{D}/a-file.txt", "{D}/a-file.txt/sub", "{D}/x\0y"]


def bad_node_at(n: int) -> st.SearchStrategy[str]:
    times = st.one_of(bad_float(0.0, v.SIM_TIME_MAX_S))
    return st.one_of(
        st.text("0123456789.:x ", max_size=8),                       # no '@'
        st.builds(lambda i: f"{i}@1.0", st.one_of(bad_int(0, v.NODE_INDEX_MAX),
                                                  st.integers(n, v.NODE_INDEX_MAX).map(str))),
        st.builds(lambda t: f"1@{t}", times))


def bad_node_window(n: int) -> st.SearchStrategy[str]:
    return st.one_of(
        bad_node_at(n),                                              # no ':' window
        st.builds(lambda i: f"{i}@0:30", st.integers(n, 10**6)),
        st.builds(lambda a, b: f"1@{a}:{b}", st.floats(0, 1000), st.floats(0, 1000)).filter(
            lambda s: float(s.split("@")[1].split(":")[0]) >= float(s.split(":")[1])),
        st.builds(lambda t: f"1@0:{t}", bad_float(0.0, v.SIM_TIME_MAX_S)))


RATES = ["corrupt", "drop", "duplicate", "delay", "byte_corrupt", "byte_drop"]
BAD_LINK_FAULTS = st.one_of(
    st.builds(lambda k, x: f"{k}={x}", st.sampled_from(RATES), bad_float(0.0, 1.0)),
    st.builds(lambda x: f"delay_us={x}", bad_int(0, 1_000_000)),
    st.text(string.ascii_lowercase, min_size=1, max_size=6).filter(
        lambda k: k not in RATES + ["delay_us"]).map(lambda k: f"{k}=0.1"),
    st.sampled_from(["corrupt", "corrupt=", "=0.1", "drop=0.1,,", "drop:0.1"]))

CONFIGS = list("abcdefghij")
IK = ["ik", "--nodes", "4", "--config", "a"]
IK_GOAL = ["ik", "--nodes", "4", "--goal", "0.05", "0", "0.15"]
SIM = ["sim", "--nodes", "4"]
SIM_GOAL = ["sim", "--nodes", "4", "--goal", "0.05", "0", "0.15"]
PTY = ["sim", "--pty", "--nodes", "4"]
CAL = ["calibrate", "--nodes", "2", "--out", "{D}/cal.json"]
CONSOLE = ["console", PORT]
SERVO = ["servo", PORT, "ping"]
PULL = ["servo", PORT, "pull", "--id", "1", "--position", "100"]
LOAD = ["servo", PORT, "pull", "--id", "1"]
RELEASE = ["servo", PORT, "release", "--id", "1"]
QUALITY = ["bench", "quality", "--quick", "--out", "{D}/q"]
SCALING = ["bench", "scaling", "--quick", "--out", "{D}/s"]
BSIM = ["bench", "sim", "--quick", "--out", "{D}/b"]

# (base argv, option, bad values); a triple option gets one bad value among good ones
OPTIONS: list[tuple[list[str], str, Any]] = [
    (IK, "--nodes", bad_int(1, 100_000)),
    (IK, "--length", bad_float(0.0, 2.0, True, True)),
    (IK, "--method", bad_choice(["distributed", "centralized", "generic"])),
    (IK, "--window", bad_int(1, 10)),
    (IK, "--config", bad_choice(CONFIGS)),
    (["ik", "--nodes", "4"], "--goal", bad_float(-32767.0, 32767.0)),
    (IK_GOAL, "--rotvec", bad_float(-4 * math.pi, 4 * math.pi)),
    (IK, "--theta-max", bad_float(0.0, math.pi, lo_open=True)),
    (IK, "--max-iterations", bad_int(1, 10_000)),
    (IK, "--plot", st.sampled_from(BAD_IMAGE)),
    (SIM, "--nodes", bad_int(1, 1000)),
    (SIM, "--config", bad_choice(CONFIGS)),
    (SIM, "--goal", bad_float(-32767.0, 32767.0)),
    (SIM_GOAL, "--rotvec", bad_float(-4 * math.pi, 4 * math.pi)),
    (SIM, "--bus", bad_choice(["uart", "can"])),
    (SIM, "--seed", bad_int(0, 2**32 - 1)),
    (SIM, "--calibration", st.sampled_from(BAD_INPUT)),
    (SIM, "--save-calibration", st.sampled_from(BAD_OUTPUT)),
    (SIM, "--hold-s", bad_float(0.0, 3600.0)),
    (SIM, "--link-faults", BAD_LINK_FAULTS),
    (SIM, "--stop-node", bad_node_at(4)),
    (SIM, "--reset-node", bad_node_at(4)),
    (PTY, "--stop-node", bad_node_at(4)),
    (PTY, "--link-faults", BAD_LINK_FAULTS),
    (PTY, "--sensor-fault", bad_node_window(4)),
    (PTY, "--speed", bad_float(0.01, 1000.0)),
    (PTY, "--seed", bad_int(0, 2**32 - 1)),
    (PTY, "--nodes", bad_int(1, 1000)),
    (SIM, "--plot", st.sampled_from(BAD_IMAGE)),
    (CAL, "--nodes", bad_int(1, 1000)),
    (CAL, "--seed", bad_int(0, 2**32 - 1)),
    (CAL, "--load-kg", bad_float(0.0, 37.0, lo_open=True)),
    (CAL, "--mode", bad_choice(["all", "each"])),
    (CAL, "--out", st.sampled_from(BAD_OUTPUT)),
    (CAL, "--plot", st.sampled_from(BAD_IMAGE)),
    (CONSOLE, "--baud", bad_int(50, 4_000_000)),
    (CONSOLE, "--timeout", bad_float(0.0, 3600.0, lo_open=True)),
    (CONSOLE, "--goal-timeout", bad_float(0.0, 3600.0, lo_open=True)),
    (CONSOLE, "--length", bad_float(0.0, 2.0, True, True)),
    (CONSOLE, "--dtr", bad_choice(["on", "off"])),
    (CONSOLE, "--rts", bad_choice(["on", "off"])),
    (SERVO, "--baud", st.one_of(bad_int(7_843, 2_000_000), st.sampled_from(["300000", "9000"]))),
    (SERVO, "--timeout", bad_float(0.0, 60.0, lo_open=True)),
    (SERVO, "--ids", st.one_of(bad_int(0, 253), st.sampled_from(["5-2", "1-999", "x-3", "al"]))),
    (["servo", PORT, "status"], "--ids", st.one_of(bad_int(0, 253))),
    (PULL, "--id", bad_int(0, 253)),
    (PULL, "--position", bad_int(0, 1023)),
    (LOAD, "--load", bad_float(1.0, 1023.0)),
    (LOAD, "--tension", st.one_of(bad_float(0.0, None, lo_open=True),
                                  st.floats(363.0, 1e300).map(str))),
    (PULL, "--pull-sign", st.sampled_from(["0", "2", "-2", "x", "", "1.0", "inf"])),
    (PULL, "--max-load", bad_int(1, 1023)),
    (PULL, "--speed", bad_int(0, 1023)),
    (PULL, "--spool-radius", bad_float(0.0, 0.1, lo_open=True)),
    (PULL, "--stall-torque", bad_float(0.0, 20.0, lo_open=True)),
    (PULL, "--pull-timeout", bad_float(0.0, 3600.0, lo_open=True)),
    (RELEASE, "--id", bad_int(0, 253)),
    (QUALITY, "--out", st.sampled_from(BAD_DIR)),
    (QUALITY, "--trials", bad_int(1, 1000)),
    (QUALITY, "--seed", bad_int(0, 2**32 - 1)),
    (QUALITY, "--nodes", bad_int(1, 1000)),
    (QUALITY, "--length", bad_float(0.0, 2.0, True, True)),
    (QUALITY, "--configs", bad_choice(CONFIGS)),
    (QUALITY, "--methods", bad_choice(["centralized", "distributed", "firmware"])),
    (QUALITY, "--window", bad_int(1, 10)),
    (QUALITY, "--twist-range", bad_float(0.0, math.pi)),
    (SCALING, "--sizes", bad_int(1, 10_000)),
    (SCALING, "--methods", bad_choice(["centralized", "distributed", "generic", "firmware"])),
    (SCALING, "--length", bad_float(0.0, 2.0, True, True)),
    (SCALING, "--window", bad_int(1, 10)),
    (SCALING, "--generic-max-n", bad_int(1, 1000)),
    (SCALING, "--budget-s", bad_float(0.0, 3600.0, lo_open=True)),
    (SCALING, "--merge", st.sampled_from(BAD_INPUT)),
    (BSIM, "--shape-nodes", bad_int(1, 200)),
    (BSIM, "--config", bad_choice(CONFIGS)),
    (BSIM, "--seed", bad_int(0, 2**32 - 1)),
]
TRIPLES = {"--goal": ["0.05", "0", "0.15"], "--rotvec": ["0", "0.1", "0"]}


def argv_with(base: list[str], option: str, value: str, slot: int, folder: Path) -> list[str]:
    value = value.replace("{D}", str(folder))
    base = [w.replace("{D}", str(folder)) for w in base]
    if option in TRIPLES:
        good = list(TRIPLES[option])
        good[slot] = value
        if option in base:  # replace the base's good triple
            at = base.index(option)
            base = base[:at] + base[at + 4:]
        return base + [option, *good]
    # --opt=value: a value such as "-h" or "-5" stays a value
    return base + [f"{option}={value}"]


def assert_refused(argv: list[str], capsys: pytest.CaptureFixture[str], option: str) -> None:
    rc = main(argv)
    out = capsys.readouterr()
    assert rc == 2, (argv, out.err)
    lines = out.err.splitlines()
    assert len(lines) == 1, (argv, out.err)
    assert "Traceback" not in out.err
    assert option in lines[0] or option.lstrip("-") in lines[0], (argv, lines[0])


@pytest.mark.parametrize(("base", "option", "values"), OPTIONS,
                         ids=[f"{b[0]} {b[1] if b[0] == 'bench' else ''} {o}".replace("  ", " ")
                              + (" (pty)" if "--pty" in b else "")
                              + (f" {b[2]}" if b[0] == "servo" else "")
                              for b, o, _ in OPTIONS])
def test_bad_option_values_are_one_line_and_exit_2(
        base: list[str], option: str, values: Any, guarded: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    @settings(max_examples=examples(6),
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(value=values, slot=st.integers(0, 2))
    def check(value: str, slot: int) -> None:
        capsys.readouterr()
        assert_refused(argv_with(base, option, value, slot, guarded), capsys, option)

    check()


# --------------------------------------------------------------- the examples

@pytest.mark.parametrize(("argv", "message"), [
    (["sim", "--stop-node", "3@inf"], "--stop-node: '3@inf': SECONDS must be in 0..86400 s"),
    (["sim", "--stop-node", "3@1e400"], "--stop-node"),
    (["servo", PORT, "ping", "--baud", "0"], "--baud: must be in 7843..2000000, got 0"),
    (["servo", PORT, "ping", "--baud", "300000"], "baud rate 300000 is not reachable"),
    (["ik", "--nodes", "5000000", "--config", "g"], "--nodes/-n: must be in 1..100000"),
    (["ik", "--nodes", str(10**12), "--config", "g"], "--nodes/-n: must be in 1..100000"),
    (["ik", "--nodes", "2001", "--config", "g"],
     "--nodes 2001 with --method distributed: must be in 1..2,000"),
    (["ik", "--nodes", "2000", "--method", "generic", "--config", "g"],
     "with --method generic: must be in 1..1,000"),
    (["ik", "--nodes", "2", "--window", "3", "--config", "g"],
     "--window 3 must be in 1..2 (at most --nodes)"),
    (["sim", "--pty", "--calibration", "README.md"], "--calibration cannot go with --pty"),
    (["sim", "--pty", "--plot", "x.png"], "--plot cannot go with --pty"),
    (["sim", "--pty", "--config", "g"], "--config cannot go with --pty"),
    (["sim", "--speed", "5"], "--speed: only with --pty"),
    (["sim", "--sensor-fault", "1@0:5"], "--sensor-fault: only with --pty"),
    (["sim", "--ik-only", "--save-calibration", "x.json"], "--save-calibration"),
    (["sim", "--nodes", "4", "--stop-node", "4@1"], "--stop-node NODE must be in 0..3"),
    (["sim", "--hold-s", "-5"], "--hold-s: must be in 0..3600 s, got '-5'"),
    (["ik", "--nodes", "4", "--config", "a", "--max-iterations", "-1"], "--max-iterations"),
    (["calibrate", "--load-kg", "1e6"], "--load-kg: must be in (0, 37] kg"),
    (["calibrate", "--nodes", "201", "--upload"], "--nodes 201 with --upload must be in 1..200"),
    (["console", PORT, "--timeout", "inf"], "--timeout: must be in (0, 3600] s, got 'inf'"),
    (["servo", PORT, "ping", "--timeout", "inf"], "--timeout"),
    (["sim", "--seed", "-1"], "--seed: must be in 0..4294967295, got -1"),
    (["ik", "--nodes", "4", "--seed", "1", "--config", "a"], "unrecognized arguments: --seed"),
    (["console", PORT, "--json"], "--json needs at least one --cmd"),
    (["ik", "--nodes", "4", "--config", "a", "--rotvec", "0", "0", "1"],
     "--rotvec goes with --goal"),
    (["bench", "quality", "--methods", "centralized,bogus"], "--methods: 'bogus' must be one of"),
    (["bench", "quality", "--nodes", "2", "--window", "3"], "--window 3 is larger than --nodes 2"),
])
def test_the_reported_cases_are_refused(argv: list[str], message: str, guarded: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert message in err


def test_ports_that_do_not_exist_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["console", PORT, "--cmd", "status"], ["servo", PORT, "ping"],
                 ["servo", PORT, "release", "--id", "1"]):
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
        assert PORT in err


def test_ik_on_two_nodes_uses_a_window_of_two(capsys: pytest.CaptureFixture[str]) -> None:
    # used to say "window must be in 1..n = 1..2, got 3" though no window was given
    rc = main(["ik", "--nodes", "2", "--config", "a", "--json"])
    assert rc in (0, 1), capsys.readouterr().err
    assert '"status"' in capsys.readouterr().out


def test_sim_pty_passes_its_fault_drills_on(monkeypatch: pytest.MonkeyPatch) -> None:
    import robomat.sim.serve

    seen: dict[str, Any] = {}
    monkeypatch.setattr(robomat.sim.serve, "serve_pty",
                        lambda n, **kwargs: seen.update(n=n, **kwargs) or 0)
    rc = main(["sim", "--pty", "--nodes", "5", "--link-faults", "corrupt=0.01,delay_us=5",
               "--stop-node", "3@2.5", "--reset-node", "1@4", "--sensor-fault", "2@0:30",
               "--speed", "10"])
    assert rc == 0
    assert seen["n"] == 5 and seen["speed"] == 10.0
    assert seen["stop_node"] == (3, 2.5) and seen["reset_node"] == (1, 4.0)
    assert seen["sensor_fault"] == (2, 0.0, 30.0)
    assert seen["link_faults"].corrupt == 0.01 and seen["link_faults"].delay_us == 5


# --------------------------------------------------------------- output files

def test_a_failed_write_leaves_no_half_file(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old\n")
    with pytest.raises(RuntimeError), v.atomic_write(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    v.write_text(target, "new\n")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_ik_plot_is_written_whole_into_a_new_folder(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "new" / "ik.png"
    rc = main(["ik", "--nodes", "3", "--config", "a", "--plot", str(path)])
    assert rc == 0, capsys.readouterr().err
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in path.parent.iterdir()] == ["ik.png"]


# --------------------------------------------------------------- console commands

def served_chain(n: int) -> PtyBridge:
    """n simulated C nodes on a pty, as `robomat sim --pty` serves them."""
    chain = Chain(n, host="raw")
    return PtyBridge(StreamEndpoint(chain.host_stream, chain.run), speed=4.0)


@pytest.fixture(scope="module")
def beam() -> Iterator[tuple[Beam, str]]:
    bridge = served_chain(4)
    bridge.start()
    link = Beam(bridge.port, timeout_s=3.0)
    yield link, bridge.port
    link.close()
    bridge.stop()


BAD_WORDS = word(st.one_of(bad_float(-32767.0, 32767.0), st.sampled_from(["1e300", "-1e300"])))
CONSOLE_BAD = [
    st.builds(lambda x: f"goal {x} 0 0.2", BAD_WORDS),
    st.builds(lambda x: f"goal 0.1 0 0.2 {x} 0 0",
              word(st.one_of(bad_float(-4 * math.pi, 4 * math.pi), st.just("1e300")))),
    st.builds(lambda k: "goal " + " ".join(["0.1"] * k), st.sampled_from([0, 1, 2, 4, 5, 7])),
    st.builds(lambda x: f"temps --interval {x}", word(bad_float(0.0, 3600.0, lo_open=True))),
    st.builds(lambda x: f"temps --count {x}", word(bad_int(1, 100_000))),
    st.builds(lambda x: f"temps --{x}", bad_choice(["watch", "interval", "count"])),
    st.builds(lambda n, k, x: f"set {n} {k} {x}", st.sampled_from(["0", "all"]),
              st.sampled_from(["kappa", "temp"]), BAD_WORDS),
    st.builds(lambda n: f"set {n} temp 40", word(st.one_of(bad_int(0, 3), st.just("-1")))),
    st.builds(lambda k: f"set 0 {k} 1", word(bad_choice(["kappa", "temp", "off"]))),
    st.builds(lambda n: f"ping {n}", word(st.one_of(bad_int(0, 3), st.just("alll")))),
    st.builds(lambda n: f"clear-fault {n}", word(bad_int(0, 3))),
    st.builds(lambda x: f"log {{D}}/tel.csv --every {x}",
              word(bad_float(0.0, 3600.0, lo_open=True))),
    st.builds(lambda p: f"log '{p}'", st.sampled_from(BAD_OUTPUT[1:4])),
    st.builds(lambda p: f"calib download '{p}'", st.sampled_from(BAD_OUTPUT[1:4])),
    st.builds(lambda p: f"calib upload '{p}'", st.sampled_from(BAD_INPUT[1:4])),
    st.builds(lambda c: f"config {c}", word(bad_choice(CONFIGS))),
    st.builds(lambda p: f"phase {p}", word(bad_choice(["hold", "positive", "negative",
                                                       "direct"]))),
    st.sampled_from(['status "unterminated', "bogus", "calib sideways x", "help bogus"]),
]


@pytest.mark.parametrize("lines", CONSOLE_BAD, ids=range(len(CONSOLE_BAD)))
def test_bad_console_arguments_are_refused_in_one_line(
        lines: Any, beam: tuple[Beam, str], guarded: Path) -> None:
    link, _ = beam
    con = Console(link, out=io.StringIO(), color=False, goal_timeout_s=5.0)

    @settings(max_examples=examples(4),
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(line=lines)
    def check(line: str) -> None:
        line = line.replace("{D}", str(guarded))
        out, err = io.StringIO(), io.StringIO()
        assert run_commands(con, [line], out=out, err=err) == 2, (line, err.getvalue())
        assert len(err.getvalue().splitlines()) == 1, (line, err.getvalue())
        r = con.execute(line)
        assert not r.ok and r.refused and not r.fatal and "\n" not in (r.error or "")

    try:
        check()
    finally:
        con.close()


def test_console_goal_1e300_exits_2_and_errors_have_units(
        capsys: pytest.CaptureFixture[str]) -> None:
    bridge = served_chain(4)
    port = bridge.start()
    try:
        check_goal_output(port, capsys)
    finally:
        bridge.stop()


def check_goal_output(port: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["console", port, "--cmd", "goal 0.1 0 0.2 1e300 0 0"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.splitlines()) == 1
    assert "RX must be in -12.5664..12.5664 rad, got '1e300'" in err
    rc = main(["console", port, "--cmd", "config g"])
    last = capsys.readouterr().out.splitlines()[-1]
    assert rc == 0
    # planar goal: the error from the nodes' curvatures, in mm and mrad (as robomat sim)
    assert re.fullmatch(r"IK converged after \d+ sweeps, tip error \d+\.\d\d mm / "
                        r"\d+\.\d\d mrad \(\d+\.\d\d s\)", last), last
    rc = main(["console", port, "--json", "--cmd", "config g", "--cmd", "config c"])
    planar, twisted = (json.loads(line) for line in capsys.readouterr().out.splitlines())
    assert rc == 0
    assert planar["error_source"] == "curvatures"
    assert 0 <= planar["position_error_m"] < 1e-3 and 0 <= planar["orientation_error_rad"] < 0.01
    # a goal with twist: the nodes report no twist, so the scaled error's bounds
    assert twisted["error_source"] == "bound"
    assert twisted["orientation_error_rad"] == pytest.approx(twisted["error"])


@pytest.mark.parametrize(("content", "message"), [
    ("[1]", "the top level must be an object"),
    ('{"parameters": 5}', "parameters must be an object"),
    ('{"parameters": {}, "trials": [{"n": 10}]}', "trials[0].method must be a string"),
    ('{"parameters": {}, "trials": [{"n": 10, "method": "centralized", "status": "x", '
     '"converged": true, "elapsed_s": NaN}]}', "trials[0].elapsed_s must be a finite number"),
    ("\xff", "cannot read it as JSON"),
])
def test_bench_merge_file_is_checked_before_the_run(
        content: str, message: str, guarded: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = guarded / "earlier.json"
    path.write_text(content, encoding="latin-1")
    rc = main(["bench", "scaling", "--quick", "--out", str(guarded / "s"), "--merge", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.splitlines()) == 1 and message in err, err
