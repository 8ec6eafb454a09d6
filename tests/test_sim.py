"""End to end: `robomat sim` and `robomat calibrate` on the simulated beam (firmware chain +
plant + tendons), the CAN transport, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robomat.firmware import solve_distributed
from robomat.reference import configurations
from robomat.reference import kinematics as kin
from robomat.sim.can import can_id, frame_bits
from robomat.sim.shape import BeamSim, ShapeOptions

L = 0.05


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robomat", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sim_json(tmp_path_factory: pytest.TempPathFactory) -> dict:
    plot = tmp_path_factory.mktemp("sim") / "sim.png"
    out = run_cli("sim", "--nodes", "6", "--config", "g", "--seed", "1", "--json",
                  "--plot", str(plot))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    data["_plot"] = plot
    data["_stderr"] = out.stderr
    return data


def test_sim_json_reports_ik_physical_and_costs(sim_json: dict) -> None:
    d = sim_json
    for key in ("nodes", "bus", "ik", "physical", "sim_time_s", "wall_time_s",
                "real_time_factor", "energy_j", "messages_per_node", "bytes_per_node"):
        assert key in d, key
    assert d["nodes"] == 6 and d["bus"] == "uart"
    assert d["ik"]["converged"] is True
    assert d["ik"]["position_error_m"] <= 1e-3 * 6 * L * 2
    # the physical beam follows the calibration tables: centimetre-level, not exact
    assert d["physical"]["position_error_m"] < 0.03
    assert d["physical"]["orientation_error_rad"] < 0.3
    assert all(p["ok"] for p in d["physical"]["phases"])
    assert d["heaters_off"] is True
    assert d["energy_j"] > 100.0
    assert d["sim_time_s"] > 300.0          # heating and cooling take minutes
    assert d["real_time_factor"] > 20.0
    assert d["_plot"].stat().st_size > 20_000
    assert "enumerated 6 nodes" in d["_stderr"]   # progress on stderr


def test_sim_ik_agrees_exactly_with_the_firmware_driver() -> None:
    n = 8
    goal = configurations.get("a").goal(n, L)
    sim = BeamSim(n, seed=3)
    sim.enumerate()
    result = sim.solve(goal)
    ref = solve_distributed(goal, n, L, planar=True)
    np.testing.assert_array_equal(result.kappa, ref.kappa)
    np.testing.assert_array_equal(result.tau, ref.tau)
    assert result.sweeps == ref.iterations


def test_can_bus_gives_the_same_ik_as_the_uart_chain() -> None:
    n = 6
    goal = configurations.get("g").goal(n, L)
    uart = BeamSim(n, seed=2, bus="uart")
    uart.enumerate()
    on_uart = uart.solve(goal)
    can_sim = BeamSim(n, seed=2, bus="can")
    can_sim.enumerate()
    on_can = can_sim.solve(goal)
    np.testing.assert_array_equal(on_can.kappa, on_uart.kappa)
    bus = can_sim.can_bus
    assert bus.frames > 0
    # every byte went through python-can frames of at most 8 bytes
    assert bus.frames >= sum(w.bytes for w in can_sim.chain._wires) / 8


def test_can_frame_model() -> None:
    assert frame_bits(8) == 67 + 64 + (54 + 64 - 1) // 4
    assert frame_bits(0) == 67 + 13
    assert can_id("host>0") == 0x1000000
    assert can_id("0>host") == 0x1000003
    assert can_id("3>4") == 0x1000008
    assert can_id("4>3") == 0x100000B
    with pytest.raises(ValueError):
        frame_bits(9)


def test_shape_change_with_a_short_hold_runs_both_tendon_phases() -> None:
    n = 5
    sim = BeamSim(n, seed=4, options=ShapeOptions(hold_s=60.0))
    sim.enumerate()
    assert sim.upload(sim.calibrate())["rejected"] == 0
    goal = configurations.get("g").goal(n, L)
    result = sim.solve(goal)
    report = sim.change_shape(goal, result)
    assert [p.phase for p in report.phases] == ["positive", "negative"]
    # both tendons were pulled near the 500 g calibration load
    assert all(abs(p.tension_n - 4.903) < 0.5 for p in report.phases)
    signs = np.sign(report.kappa_physical[np.abs(result.kappa) > 1.0])
    assert np.all(signs == np.sign(result.kappa[np.abs(result.kappa) > 1.0]))
    assert sim.heaters_off()
    dp, _ = kin.pose_error(sim.plant.tip_pose(), goal)
    assert dp == pytest.approx(report.position_error_m)


@pytest.mark.parametrize(("args", "message"), [
    (["--nodes", "0"], "--nodes/-n: must be in 1..1000, got 0"),
    (["--nodes", "201"], "--nodes 201 must be in 1..200 for a shape change"),
    (["--config", "zz"], "--config: invalid choice: 'zz'"),
    (["--config", "c"], "has twist"),
    (["--goal", "0.1", "0.2", "0.3"], "Y must be 0"),
    (["--goal", "0.1", "0", "0.3", "--rotvec", "0.1", "0", "0"], "about y"),
    (["--link-faults", "bogus=1"], "'bogus=1' must be NAME=NUMBER with NAME one of corrupt"),
    (["--stop-node", "99@1"], "--stop-node NODE must be in 0..9, got 99"),
])
def test_sim_bad_input_is_one_line(args: list[str], message: str) -> None:
    out = run_cli("sim", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert len(out.stderr.splitlines()) == 1
    assert "Traceback" not in out.stderr


def test_calibrate_cli_saves_plots_and_uploads(tmp_path: Path) -> None:
    table = tmp_path / "cal.json"
    plot = tmp_path / "cal.png"
    out = run_cli("calibrate", "--nodes", "4", "--out", str(table), "--plot", str(plot),
                  "--upload", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["uploaded"]["accepted"] == 8 and data["uploaded"]["rejected"] == 0
    assert data["uploaded"]["mismatched"] == 0
    assert table.exists() and plot.stat().st_size > 20_000
    saved = json.loads(table.read_text())
    assert len(saved["elements"]) == 4


@pytest.mark.parametrize(("drill", "expected"), [
    ("--stop-node", "node 3 stopped answering (noticed by node 2 during heating (positive))"),
    ("--reset-node", "node 3 reset (noticed by node 2 and node 4 during heating (positive))"),
])
def test_a_node_that_stops_or_resets_is_named_and_heaters_end_off(drill: str,
                                                                  expected: str) -> None:
    # At 5 s simulated the IK is done and the first tendon phase is heating.
    out = run_cli("sim", "--nodes", "6", "--config", "a", drill, "3@5", "--json")
    assert out.returncode == 2
    assert out.stderr.splitlines()[-1] == f"robomat sim: error: {expected}"
    data = json.loads(out.stdout)
    assert data["heaters_off"] is True
    assert data["faults"]
    assert data["ik"]["converged"] is True
    assert data["sim_time_s"] < 30.0   # detected promptly, nothing hung


def test_lossy_links_give_the_same_ik_as_clean_ones() -> None:
    clean = run_cli("sim", "--nodes", "20", "--config", "g", "--ik-only", "--json")
    lossy = run_cli("sim", "--nodes", "20", "--config", "g", "--ik-only", "--json",
                    "--link-faults", "corrupt=0.01,drop=0.01")
    assert clean.returncode == 0 and lossy.returncode == 0, lossy.stderr
    a, b = json.loads(clean.stdout), json.loads(lossy.stdout)
    assert a["ik"]["kappa"] == b["ik"]["kappa"]
    assert b["link"]["retransmits"] > 0
    assert b["injected"]["corrupt"] + b["injected"]["drop"] > 0


def test_bench_sim_quick_writes_table_json_and_plot(tmp_path: Path) -> None:
    out = run_cli("bench", "sim", "--quick", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "sim.json").read_text())
    rows = data["ik"]
    assert {r["bus"] for r in rows} == {"uart", "can"}
    assert all(r["status"] == "converged" for r in rows)
    # Per sweep each node but one end sends one prefix and one suffix frame, and every node
    # but the tip forwards the goal once: from straight (the benchmark's start) there is no
    # first backward pass.
    for r in rows:
        n, sweeps = r["n"], r["sweeps"]
        expected = (n - 1) / n * (1 + 2 * sweeps) / sweeps
        assert r["messages_per_node_per_sweep"] == pytest.approx(expected), r
    # the speed itself is the benchmark's to print, not a test's to assert
    assert data["shape_change"]["real_time_factor"] > 0.0
    assert data["shape_change"]["phases_ok"] and data["shape_change"]["heaters_off"]
    assert (tmp_path / "sim.png").stat().st_size > 20_000
    assert "real time" in out.stdout
    loss = json.loads((tmp_path / "sim_loss.json").read_text())
    rows = {(r["bus"], r["p"]): r for r in loss["rows"]}
    assert set(rows) == {("uart", 0.0), ("uart", 0.1), ("can", 0.1)}
    assert all(r["converged"] == r["trials"] == 2 for r in rows.values())
    assert "loss sweep: 10 nodes" in out.stdout
    assert (tmp_path / "sim_loss.png").stat().st_size > 10_000


def test_ik_only_solves_a_twisted_configuration_in_3d_on_the_mcus() -> None:
    out = run_cli("sim", "--nodes", "8", "--config", "c", "--ik-only", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["ik"]["converged"] is True
    assert data["ik"]["position_error_m"] <= 2 * 1e-3 * 8 * L
    assert "physical" not in data and data["energy_j"] == 0.0
