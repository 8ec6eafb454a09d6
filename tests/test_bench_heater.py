"""``robomat bench heater``: the no-false-trip benchmark of the heater safety (--quick)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from robomat import cli
from robomat.bench import heater
from robomat.firmware import thermal


def test_quick_bench_runs_nominal_cycles_without_trips(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "heater", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "20 nominal heat-hold-cool cycles" in out and ": 0 trips;" in out
    data = json.loads((tmp_path / "heater.json").read_text())
    assert data["cycles"] == 20 and data["trips"] == 0 and len(data["trials"]) == 20
    checks = {row["check"] for row in data["summary"]}
    assert checks == {"MAXTEMP", "WATCH", "RUNAWAY", "HEATER_POWER", "SENSOR_STUCK"}
    for row in data["summary"]:
        assert row["margin"] > 0.0, row  # every nominal run stayed clear of its threshold
    assert all(r["reached"] for r in data["trials"])  # they were heat-hold-cool cycles
    assert data["thresholds"]["power_margin"] == 1.25 and data["thresholds"]["stuck_s"] == 30
    assert (tmp_path / "heater.png").stat().st_size > 20_000
    assert "HEATER_POWER" in (tmp_path / "heater.md").read_text()


def test_the_bench_sees_a_trip_when_a_threshold_is_too_tight() -> None:
    # an ambient estimate of 30 C (above every room of the bench) and no margin: holding any
    # setpoint below ~40 C then looks like far too much power, and the bench must say so
    cfg = thermal.HeaterSafety.default_config()
    cfg.ambient_c_q8 = 30 * 256
    cfg.power_margin_q8 = 256
    records = heater._beam(6, seed=3, rng=np.random.default_rng(5), cfg=cfg)
    low = [r for r in records if r["setpoint_c"] < 40.0]
    assert low, "the seed should give a low setpoint"
    assert all(r["fault"] == thermal.HeaterFault.HEATER_POWER for r in low)
    assert all(r["power_ratio_sustained"] > 1.0 for r in low)
