"""The benchmarks: quick runs through the CLI, their JSON and PNG, the exponent fit, the
goal generator, the firmware hook and the bench-module discovery."""

from __future__ import annotations

import io
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from robomat import bench, cli
from robomat.bench import common, goals, quality, scaling
from robomat.reference import ik
from robomat.reference import kinematics as kin

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > 5_000  # a real figure, not an empty canvas


@pytest.fixture
def no_firmware(monkeypatch: pytest.MonkeyPatch) -> None:
    """The quick runs test the benches, not the C path (which has its own tests)."""
    monkeypatch.setattr(common, "firmware_solver",
                        lambda: (None, "robomat.firmware.solve_distributed hidden by the test"))


# ------------------------------------------------------------------------- quick runs


def test_scaling_quick_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           no_firmware: None) -> None:
    assert cli.main(["bench", "scaling", "--quick", "--out", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert_png(tmp_path / "scaling.png")
    assert data["bench"] == "scaling"
    assert data["parameters"]["sizes"] == list(scaling.QUICK_SIZES)
    assert data["parameters"]["trials"] == scaling.QUICK_TRIALS
    assert "firmware" in data["skipped"]
    assert "firmware: skipped" in out and "skipping firmware" in err
    assert "scaling: " in err and "100%" in err  # progress reached the end
    # Every (n, method) ran every trial: generic too, all quick sizes are <= 300.
    cells = {(t["n"], t["method"]) for t in data["trials"]}
    assert cells == {(n, m) for n in scaling.QUICK_SIZES
                     for m in ("centralized", "distributed", "generic")}
    assert len(data["trials"]) == len(cells) * scaling.QUICK_TRIALS
    for t in data["trials"]:
        assert t["status"] in ik.STATUSES
        assert t["elapsed_s"] > 0 and t["iterations"] >= 0
        if t["method"] == "distributed":
            # One window solve per window-owning node per sweep, at most.
            assert t["local_solves_per_node_per_sweep"] == pytest.approx(
                (t["n"] - 2) / t["n"])
            # from straight: the goal, then two passes a sweep
            assert t["messages"] == (t["n"] - 1) * (1 + 2 * t["iterations"])
        else:
            assert t["local_solves_per_node_per_sweep"] is None
            assert t["time_per_iteration_s"] == pytest.approx(t["elapsed_s"] / t["iterations"])
    # Straight start to smooth reachable goals: the reference solvers get there.
    for row in data["summary"]:
        if row["method"] in ("centralized", "distributed"):
            assert row["success_rate"] == 1.0, row
    assert set(data["exponents"]) == {"centralized", "distributed", "generic"}
    assert "| n " in out and "Fitted growth exponents" in out


def test_quality_quick_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           no_firmware: None) -> None:
    assert cli.main(["bench", "quality", "--quick", "--out", str(tmp_path)]) == 0
    out, _ = capsys.readouterr()
    data = json.loads((tmp_path / "quality.json").read_text())
    assert_png(tmp_path / "quality.png")
    assert_png(tmp_path / "quality_g.png")
    assert data["parameters"]["configs"] == list(quality.QUICK_CONFIGS)
    assert data["parameters"]["nodes"] == 10
    assert len(data["trials"]) == 3 * 3 * quality.QUICK_TRIALS  # the float methods
    for row in data["summary"]:
        assert row["trials"] == quality.QUICK_TRIALS
        assert 0.0 <= row["success_rate"] <= 1.0
        assert row["median_position_error_m"] <= row["p95_position_error_m"]
        assert row["median_orientation_error_rad"] <= row["p95_orientation_error_rad"]
        assert sum(row["statuses"].values()) == row["trials"]
    # The same starts for both methods: identical start -> the two records share a trial id.
    for t in data["trials"]:
        goal_tip = np.array(data["goal_tips_m"][t["config"]])
        assert np.linalg.norm(np.array(t["tip_m"]) - goal_tip) == pytest.approx(
            t["position_error_m"], abs=2e-6)
        assert ("kappa" in t) == (t["config"] == "g")
    g = data["goal_shape"]
    tip = kin.tip_pose(g["kappa"], g["tau"], 0.05)
    assert tip[:3, 3] == pytest.approx(data["goal_tips_m"]["g"])
    assert "Targets (issue 2)" in out


def test_quality_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "quality", "--configs", "z", "--out", "/nonexistent"]) == 2
    assert "--configs: invalid choice: 'z'" in capsys.readouterr().err
    assert cli.main(["bench", "scaling", "--methods", "magic", "--out", "/nonexistent"]) == 2
    assert "--methods: 'magic' must be one of" in capsys.readouterr().err


# ------------------------------------------------------------------------ firmware hook


def test_firmware_is_used_as_soon_as_it_exists(monkeypatch: pytest.MonkeyPatch) -> None:
    import robomat.firmware

    calls: list[tuple[int, int]] = []

    def fake(goal: np.ndarray, n: int, length: float, window: int = 3, kappa0=None,
             tau0=None, planar: bool = False, position_only: bool = False,
             **options) -> ik.IKResult:
        calls.append((n, window))
        return ik.solve(goal, n, length, method="distributed", window=window, kappa0=kappa0,
                        tau0=tau0, planar=planar, position_only=position_only, **options)

    monkeypatch.setattr(robomat.firmware, "solve_distributed", fake, raising=False)
    data = scaling.measure([10, 20], ["firmware"], 1, 3, 0.05, 3, 300, 60.0)
    assert data["skipped"] == {}
    assert [t["method"] for t in data["trials"]] == ["firmware", "firmware"]
    assert calls[1:] == [(10, 3), (20, 3)]  # after the warm-up solve
    assert all(t["local_solves_per_node_per_sweep"] is not None for t in data["trials"])
    assert any("firmware" in line["target"] for line in scaling.targets(data))

    qdata = quality.measure(["a"], ["distributed", "firmware"], 2, 3, 10, 0.05, 3, math.pi)
    by = {(t["method"], t["trial"]): t for t in qdata["trials"]}
    for trial in range(2):  # the fake is the float solver, so the results agree exactly
        assert by[("firmware", trial)]["tip_m"] == by[("distributed", trial)]["tip_m"]


def test_a_broken_firmware_is_skipped_with_its_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import robomat.firmware

    def broken(*args, **kwargs) -> ik.IKResult:
        raise RuntimeError("cffi build failed")

    monkeypatch.setattr(robomat.firmware, "solve_distributed", broken, raising=False)
    data = scaling.measure([10], ["centralized", "firmware"], 1, 0, 0.05, 3, 300, 60.0)
    assert data["skipped"]["firmware"] == ("failed on a 10-element probe: RuntimeError: "
                                           "cffi build failed")
    assert {t["method"] for t in data["trials"]} == {"centralized"}


def test_merge_keeps_the_earlier_methods(tmp_path: Path, no_firmware: None) -> None:
    first = tmp_path / "first"
    assert cli.main(["bench", "scaling", "--sizes", "10", "30", "--trials", "1", "--methods",
                     "centralized", "generic", "--out", str(first)]) == 0
    second = tmp_path / "second"
    assert cli.main(["bench", "scaling", "--sizes", "10", "30", "--trials", "1", "--methods",
                     "centralized", "firmware", "--merge", str(first / "scaling.json"),
                     "--out", str(second)]) == 0
    data = json.loads((second / "scaling.json").read_text())
    assert data["merged_from"]["methods"] == ["generic"]
    # centralized comes from this run only; generic from the earlier one, same goals.
    assert sorted((t["method"], t["n"]) for t in data["trials"]) == [
        ("centralized", 10), ("centralized", 30), ("generic", 10), ("generic", 30)]
    assert {r["method"] for r in data["summary"]} == {"centralized", "generic"}
    assert "firmware" in data["skipped"]
    assert cli.main(["bench", "scaling", "--sizes", "10", "--trials", "1", "--seed", "9",
                     "--methods", "centralized", "--merge", str(first / "scaling.json"),
                     "--out", str(second)]) == 2  # other seed: other goals, refused


def test_firmware_missing_is_a_note(monkeypatch: pytest.MonkeyPatch) -> None:
    import robomat.firmware

    monkeypatch.delattr(robomat.firmware, "solve_distributed", raising=False)
    solver, why = common.firmware_solver()
    assert solver is None and "solve_distributed" in why
    data = scaling.measure([10], ["centralized", "firmware"], 1, 0, 0.05, 3, 300, 60.0)
    assert list(data["skipped"]) == ["firmware"]
    assert {t["method"] for t in data["trials"]} == {"centralized"}
    assert "firmware: skipped" in scaling.report(data)


# ------------------------------------------------------------------------- statistics


def test_fit_exponent_recovers_the_slope() -> None:
    rng = np.random.default_rng(7)
    ns = np.array([10, 30, 100, 300, 1000, 3000, 10_000], dtype=float)
    for slope in (1.0, 1.5, 2.0):
        t = 3e-6 * ns**slope * np.exp(rng.normal(0.0, 0.02, ns.size))
        assert common.fit_exponent(ns, t) == pytest.approx(slope, abs=0.03)
    # Only n = 100..10,000 count: a fixed cost at small n must not bend the fit.
    t = 1e-6 * ns**1.1
    t[:2] = 1.0
    assert common.fit_exponent(ns, t) == pytest.approx(1.1, abs=1e-9)
    # Non-positive or NaN values are left out; fewer than two sizes -> no fit.
    assert common.fit_exponent([100, 300, 1000], [1.0, math.nan, 10.0]) == pytest.approx(
        1.0, abs=1e-9)
    assert common.fit_exponent([100, 100], [1.0, 2.0]) is None
    assert common.fit_exponent([10, 30], [1.0, 2.0]) is None


def test_scaling_targets_report_the_margin() -> None:
    data = {"exponents": {"centralized": {"time_per_iteration": 1.05},
                          "distributed": {"time_to_converge": 1.42}},
            "summary": [{"method": "distributed", "n": n,
                         "median_local_solves_per_node_per_sweep": (n - 2) / n}
                        for n in (100, 1000)],
            "skipped": {}}
    lines = {t["target"]: t for t in scaling.targets(data)}
    assert lines["centralized time per iteration exponent <= 1.2"]["verdict"] == "met"
    assert lines["distributed time-to-converge exponent <= 1.3"]["verdict"] == \
        "MISSED by 0.12"


def test_quality_targets_name_the_failing_configuration() -> None:
    def row(config: str, method: str, ok: int) -> dict:
        return {"config": config, "method": method, "trials": 100, "converged": ok,
                "success_rate": ok / 100}

    summary = [row("a", "centralized", 100), row("a", "distributed", 100),
               row("d", "centralized", 97), row("d", "distributed", 40),
               row("g", "centralized", 90), row("g", "distributed", 95)]
    lines = quality.targets({"summary": summary})
    assert lines[0]["verdict"] == "MISSED on d (40% < 97%)"
    assert lines[0]["measured"] == "overall distributed 78.3% vs centralized 95.7%"
    assert lines[1]["verdict"] == "met"  # centralized on a, d
    assert lines[2]["verdict"] == "MISSED on d (40%, 55 points short)"


def test_tail_rate_is_the_mean_shrink_factor() -> None:
    history = [2.0 * 0.9**k for k in range(30)]
    assert common.tail_rate(history) == pytest.approx(0.9, abs=1e-4)
    assert common.tail_rate([1.0, 0.5, 0.25], span=2) == pytest.approx(0.5)
    assert common.tail_rate([1.0, 0.5], span=2) is None


def test_json_is_strict() -> None:
    assert common.json_safe({"a": math.nan, "b": [np.float64(1.5), math.inf],
                             "c": np.int64(3)}) == {"a": None, "b": [1.5, None], "c": 3}


# ----------------------------------------------------------------------------- goals


@pytest.mark.parametrize("n", [3, 10, 100, 10_000])
def test_random_goals_are_reachable_and_smooth(n: int) -> None:
    for trial in range(5):
        goal = goals.random_goal(goals.trial_rng(1, n, trial), n, 0.05)
        theta = goal.kappa * 0.05
        assert np.max(np.abs(theta)) <= goals.BEND_MARGIN * 0.5 + 1e-12
        assert goal.pose == pytest.approx(kin.tip_pose(goal.kappa, goal.tau, 0.05))
        if n >= 100:  # enough elements to hold the whole bend under the limit
            assert goals.TOTAL_BEND_RAD[0] - 1e-9 <= goal.total_bend_rad \
                <= goals.TOTAL_BEND_RAD[1] + 1e-9
            assert goals.TOTAL_TWIST_RAD[0] - 1e-9 <= goal.total_twist_rad \
                <= goals.TOTAL_TWIST_RAD[1] + 1e-9
            # Smooth: neighbours differ by a small fraction of the largest bend.
            assert np.max(np.abs(np.diff(theta))) < 0.1 * np.max(np.abs(theta))
    a = goals.random_goal(goals.trial_rng(1, n, 0), n, 0.05)
    b = goals.random_goal(goals.trial_rng(1, n, 0), n, 0.05)
    c = goals.random_goal(goals.trial_rng(2, n, 0), n, 0.05)
    assert np.array_equal(a.pose, b.pose) and not np.array_equal(a.pose, c.pose)


def test_random_goal_shape_does_not_depend_on_n() -> None:
    # The same draw at n and 10 n: the profiles sample one curve, so the tips nearly agree
    # for the same beam length.
    small = goals.random_goal(goals.trial_rng(4, 0, 0), 1000, 0.01)
    big = goals.random_goal(goals.trial_rng(4, 0, 0), 10_000, 0.001)
    assert np.linalg.norm(small.pose[:3, 3] - big.pose[:3, 3]) < 1e-2 * 10.0
    assert small.total_bend_rad == pytest.approx(big.total_bend_rad)


def test_random_starts_cover_the_ranges() -> None:
    kappa, tau = goals.random_start(np.random.default_rng(0), 5000, 0.05, 0.5, math.pi)
    theta = kappa * 0.05
    assert np.max(np.abs(theta)) <= 0.5 and np.max(np.abs(theta)) > 0.49
    assert -math.pi <= tau.min() < -3.0 and 3.0 < tau.max() < math.pi
    with pytest.raises(ValueError, match="n must be >= 1"):
        goals.random_goal(np.random.default_rng(0), 0, 0.05)


# -------------------------------------------------------------------- progress, tables


class FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_redraws_on_a_tty_and_prints_lines_otherwise() -> None:
    tty = FakeTTY()
    p = common.Progress(3, "x", stream=tty)
    for _ in range(3):
        p.step("work")
    text = tty.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "x: 3/3 (100%)" in text
    log = io.StringIO()
    p = common.Progress(1000, "y", stream=log, interval_s=3600.0)
    for _ in range(1000):
        p.step()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2  # the first step and the last, nothing in between
    assert lines[-1].startswith("y: 1000/1000 (100%)")


def test_format_table_and_time() -> None:
    table = common.format_table(["a", "bb"], [[1, 2.5], [None, math.nan]])
    assert table.splitlines() == ["| a | bb  |", "|---|-----|", "| 1 | 2.5 |", "| - | -   |"]
    assert common.format_time(2.5e-4) == "250 us"
    assert common.format_time(0.0123) == "12.3 ms"
    assert common.format_time(3.0) == "3.00 s"


# --------------------------------------------------------------------------- discovery


def test_bench_modules_are_discovered(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert {"quality", "scaling"} <= set(bench.discover())  # others add theirs (sim)
    plugin = tmp_path / "demo_bench.py"
    plugin.write_text(
        "NAME = 'demo'\nHELP = 'a demo bench'\n"
        "def register(parser):\n    parser.add_argument('--level', type=int, default=1)\n"
        "def run(args):\n"
        "    print('demo', args.level, args.quick, args.trials, args.out.name)\n"
        "    return 0\n")
    monkeypatch.setattr(bench, "__path__", [*bench.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "robomat.bench.demo_bench", raising=False)
    try:
        assert "demo" in bench.discover()
        assert cli.main(["bench", "demo", "--level", "4", "--quick", "--trials", "2"]) == 0
        assert capsys.readouterr().out.strip() == "demo 4 True 2 demo"
    finally:
        sys.modules.pop("robomat.bench.demo_bench", None)


def test_a_broken_bench_module_does_not_hide_the_others(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "broken_bench.py").write_text("import no_such_module_here\nNAME = 'x'\n")
    monkeypatch.setattr(bench, "__path__", [*bench.__path__, str(tmp_path)])
    try:
        found = bench.discover()
        assert {"quality", "scaling", "broken_bench"} <= set(found)
        assert cli.main(["bench", "broken_bench"]) == 2
        assert "robomat.bench.broken_bench failed to import: ModuleNotFoundError" in \
            capsys.readouterr().err
    finally:
        sys.modules.pop("robomat.bench.broken_bench", None)
