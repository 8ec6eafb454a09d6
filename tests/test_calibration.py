"""The Figure 11 calibration procedure on the simulated beam (robomat.hardware.calibration)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from robomat.errors import InputError
from robomat.hardware import calibration as cal_mod
from robomat.hardware.calibration import (
    DIRECTIONS,
    Calibration,
    tables_from_arrays,
    validate_table,
)
from robomat.sim.calibration import CalibrationOptions, calibrate
from robomat.sim.plant import BeamPlant, weight_tension_n

LOAD_N = weight_tension_n(0.5)


@pytest.fixture(scope="module")
def five() -> tuple[BeamPlant, Calibration]:
    plant = BeamPlant(5, seed=0)
    return plant, calibrate(plant)


def test_tables_are_valid_firmware_tables(five: tuple[BeamPlant, Calibration]) -> None:
    _, cal = five
    assert cal.n == 5
    for direction in DIRECTIONS:
        for i in range(cal.n):
            pts = cal.table(i, direction)
            validate_table(pts, direction)  # raises if not
            assert len(pts) == 10
            temps = [p[0] for p in pts]
            kappas = np.array([p[1] for p in pts])
            assert all(b > a for a, b in zip(temps, temps[1:], strict=False))
            assert 20.0 <= temps[0] and temps[-1] <= 65.0
            assert np.all(np.diff(np.abs(kappas)) >= 0.0)
            sign = 1.0 if direction == "positive" else -1.0
            assert np.all(sign * kappas >= 0.0) and np.all(np.abs(kappas) <= 20.0)
            # Cold: no bending; hot: a real range of motion.
            assert abs(kappas[0]) < 0.1
            assert abs(kappas[-1]) > 8.0


def test_tables_follow_the_plant_and_differ_between_elements(
        five: tuple[BeamPlant, Calibration]) -> None:
    _, cal = five
    fresh = BeamPlant(5, seed=0)  # the same build, straight
    for direction, (f_pos, f_neg) in zip(DIRECTIONS, ((LOAD_N, 0.0), (0.0, LOAD_N)),
                                         strict=True):
        for i in range(5):
            pts = cal.table(i, direction)
            for temp_c, kappa in pts[4:]:  # from 47 C on the curvature has settled
                eq = fresh.equilibrium_kappa_per_m(np.full(5, temp_c), f_pos, f_neg)[i]
                assert kappa == pytest.approx(eq, abs=0.1 + 0.05 * abs(eq))
        at_50 = np.array([abs(cal.table(i, direction)[5][1]) for i in range(5)])
        assert at_50.max() / at_50.min() > 1.3  # manufacturing differences show


def test_setpoint_lookup_reaches_the_curvature_on_the_plant(
        five: tuple[BeamPlant, Calibration]) -> None:
    """Closing the loop: the table's temperature for 5 1/m gives ~5 1/m under the load."""
    _, cal = five
    for target, tension in ((5.0, {"tension_pos_n": LOAD_N}), (-5.0, {"tension_neg_n": LOAD_N})):
        plant = BeamPlant(5, seed=0)
        setpoints = np.array([cal.setpoint_c(i, target) for i in range(5)])
        assert np.all((setpoints > 44.0) & (setpoints < 56.0))
        p = plant.params
        for _ in range(1500):
            err = setpoints - plant.temperatures_c
            ff = p.ambient_conductance_w_per_k * (setpoints - p.ambient_c) / p.full_power_w
            plant.step(1.0, np.clip(ff + 0.2 * err, 0.0, p.one_watt_duty), **tension)
        assert plant.kappa_per_m == pytest.approx(np.full(5, target), abs=0.35)


def test_save_load_round_trip(five: tuple[BeamPlant, Calibration], tmp_path: Path) -> None:
    _, cal = five
    path = cal.save(tmp_path / "sub" / "cal.json")
    data = json.loads(path.read_text())
    assert data["format"] == "robomat-calibration" and data["version"] == 1
    meta = data["metadata"]
    assert meta["plant_seed"] == 0 and meta["load_kg"] == 0.5
    assert meta["load_n"] == pytest.approx(4.903325)
    assert meta["mode"] == "all" and meta["n_elements"] == 5
    assert "created_utc" in meta and meta["sim_time_s"] > 0 and meta["energy_j"] > 0
    assert set(data["elements"][0]["positive"]) == {"temp_c", "kappa_per_m"}
    back = cal_mod.load(path)
    assert back.positive == cal.positive and back.negative == cal.negative
    assert back.metadata == cal.metadata


def test_load_rejects_bad_files(tmp_path: Path, five: tuple[BeamPlant, Calibration]) -> None:
    _, cal = five
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.load(bad)
    data = cal.to_json()
    data["elements"][2]["negative"]["kappa_per_m"][5] = 3.0  # wrong sign
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match="element 2 negative"):
        Calibration.load(bad)
    data = cal.to_json()
    data["format"] = "other"
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match="robomat-calibration"):
        Calibration.load(bad)


@pytest.mark.parametrize("points, direction, message", [
    ([(25.0, 0.0)], "positive", "2..12 points"),
    ([(25.0, 0.0), (25.0, 1.0)], "positive", "increase strictly"),
    ([(19.0, 0.0), (25.0, 1.0)], "positive", "outside 20.0..65.0"),
    ([(25.0, 0.0), (66.0, 1.0)], "positive", "outside 20.0..65.0"),
    ([(25.0, 2.0), (30.0, 1.0)], "positive", "must not decrease"),
    ([(25.0, 0.0), (30.0, 21.0)], "positive", "20.0 1/m"),
    ([(25.0, 0.0), (30.0, 1.0)], "negative", "negative range"),
    ([(25.0, -1.0), (30.0, -0.5)], "negative", "must not decrease"),
    ([(25.0, 0.0), (30.0, 1.0)], "sideways", "direction"),
])
def test_validate_table_rejects(points: list[tuple[float, float]], direction: str,
                                message: str) -> None:
    with pytest.raises(InputError, match=message):
        validate_table(points, direction)


def test_setpoint_interpolates_and_clamps() -> None:
    cal = tables_from_arrays([[30.0], [40.0], [50.0]], [[0.0], [2.0], [6.0]],
                             [[0.0], [-1.0], [-3.0]])
    assert cal.setpoint_c(0, 4.0) == pytest.approx(45.0)
    assert cal.setpoint_c(0, -2.0) == pytest.approx(45.0)
    assert cal.setpoint_c(0, 0.0) == pytest.approx(30.0)
    assert cal.setpoint_c(0, 9.0) == pytest.approx(50.0)   # beyond the table: hottest point
    flat = tables_from_arrays([[30.0], [40.0], [50.0]], [[0.0], [0.0], [6.0]],
                              [[0.0], [0.0], [-3.0]])
    assert flat.setpoint_c(0, 3.0) == pytest.approx(45.0)


def test_calibration_is_seeded_and_each_mode_works() -> None:
    opts = CalibrationOptions(setpoints_c=(25.0, 44.0, 50.0, 56.0, 60.0), max_hold_s=400.0)
    a = calibrate(BeamPlant(3, seed=4), opts)
    b = calibrate(BeamPlant(3, seed=4), opts)
    assert a.positive == b.positive and a.negative == b.negative
    each = calibrate(BeamPlant(3, seed=4), opts, mode="each")
    assert each.metadata["mode"] == "each"
    assert each.metadata["sim_time_s"] > 2.5 * a.metadata["sim_time_s"]
    for direction in DIRECTIONS:
        for i in range(3):
            hot_all = a.table(i, direction)[-1][1]
            hot_each = each.table(i, direction)[-1][1]
            assert hot_each == pytest.approx(hot_all, abs=0.3)
    with pytest.raises(InputError, match="mode"):
        calibrate(BeamPlant(2), opts, mode="some")


def test_calibration_ends_cold_unloaded_and_respects_the_power_limit() -> None:
    plant = BeamPlant(4, seed=2)
    opts = CalibrationOptions(setpoints_c=(25.0, 45.0, 55.0), max_hold_s=300.0)
    cal = calibrate(plant, opts)
    assert np.all(plant.temperatures_c <= opts.cool_to_c + 0.5)
    assert plant.tension_pos_n == 0.0 and plant.tension_neg_n == 0.0
    # Average power per element never above 1 W.
    assert cal.metadata["energy_j"] <= 4 * 1.0 * cal.metadata["sim_time_s"] + 1e-6


def test_bad_options_are_rejected() -> None:
    with pytest.raises(InputError, match="increase by"):
        CalibrationOptions(setpoints_c=(30.0, 30.5, 40.0))
    with pytest.raises(InputError, match="within"):
        CalibrationOptions(setpoints_c=(30.0, 64.5))
    with pytest.raises(InputError, match="load_kg"):
        CalibrationOptions(load_kg=0.0)


def test_plot_writes_a_png(five: tuple[BeamPlant, Calibration], tmp_path: Path) -> None:
    _, cal = five
    out = cal.plot(tmp_path / "fig11.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000


def test_the_firmware_accepts_every_table_and_agrees_on_lookups(
        five: tuple[BeamPlant, Calibration]) -> None:
    """The limits here are the firmware's (rm_calib.h), and its rm_calib_load takes the
    tables as they are; its setpoint lookup matches the float reference."""
    from robomat import _native
    from robomat.firmware.thermal import CalibrationTable

    lib = _native.load().lib
    assert cal_mod.TABLE_POINTS_MAX == lib.RM_CALIB_MAX_POINTS
    assert cal_mod.TABLE_TEMP_MIN_C == lib.RM_CALIB_TEMP_MIN_C
    assert cal_mod.TABLE_TEMP_MAX_C == lib.RM_CALIB_TEMP_MAX_C
    assert cal_mod.TABLE_KAPPA_MAX_PER_M == lib.RM_CALIB_KAPPA_MAX_PER_M
    _, cal = five
    for i in range(cal.n):
        table = CalibrationTable()
        for direction, fw_dir in (("positive", "pos"), ("negative", "neg")):
            pts = cal.table(i, direction)
            table.load(fw_dir, [p[0] for p in pts], [p[1] for p in pts])
        for target in (-7.0, -3.0, 1.0, 4.0, 8.0):
            assert table.temp_for(target).value == pytest.approx(cal.setpoint_c(i, target),
                                                                 abs=0.05)
