"""The plant model of the physical beam (robomat.sim.plant), with real numbers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.errors import InputError
from robomat.reference import kinematics as kin
from robomat.reference import thermistor
from robomat.sim.plant import (
    DUTY_Q15_ONE,
    BeamPlant,
    PlantParams,
    adc_ratio_from_temperature,
    temperature_from_adc,
    weight_tension_n,
)

LOAD_N = weight_tension_n(0.5)


def heat_to(plant: BeamPlant, target_c: float, dt_s: float = 1.0, max_s: float = 3600.0,
            duty: float | None = None, **tension: float) -> float:
    """Full allowed power (1 W) until every element reaches target_c; returns seconds."""
    d = plant.params.one_watt_duty if duty is None else duty
    elapsed = 0.0
    while plant.temperatures_c.min() < target_c:
        plant.step(dt_s, d, **tension)
        elapsed += dt_s
        assert elapsed < max_s, f"did not reach {target_c} C in {max_s} s"
    return elapsed


def hold(plant: BeamPlant, target_c: float, seconds: float, dt_s: float = 1.0,
         **tension: float) -> None:
    """Proportional hold on the true temperature (the plant, not a controller, is tested)."""
    p = plant.params
    for _ in range(round(seconds / dt_s)):
        err = target_c - plant.temperatures_c
        ff = p.ambient_conductance_w_per_k * (target_c - p.ambient_c) / p.full_power_w
        duty = np.clip(ff + 0.2 * err, 0.0, p.one_watt_duty)
        plant.step(dt_s, duty, **tension)


def cool(plant: BeamPlant, seconds: float, dt_s: float = 1.0, **tension: float) -> None:
    for _ in range(round(seconds / dt_s)):
        plant.step(dt_s, 0.0, **tension)


# -- thermal ---------------------------------------------------------------------------------

def test_full_power_is_v_squared_over_r_and_one_watt_duty() -> None:
    p = PlantParams()
    assert p.full_power_w == pytest.approx(12.0 ** 2 / 60.0)
    assert p.one_watt_duty * p.full_power_w == pytest.approx(1.0)


def test_heat_up_22_to_55_c_at_1_w_takes_minutes() -> None:
    # Documented range (docs/plant.md): 2..6 min for one element alone at 1 W.
    single = BeamPlant(1)
    seconds = heat_to(single, 55.0)
    assert 120.0 <= seconds <= 360.0
    # A whole beam heated together loses nothing through its ribs: a little faster.
    beam = BeamPlant(5)
    together = heat_to(beam, 55.0)
    assert 120.0 <= together <= seconds


def test_heat_up_time_matches_the_lumped_solution() -> None:
    p = PlantParams(rib_conductance_w_per_k=0.0)
    plant = BeamPlant(1, params=p)
    seconds = heat_to(plant, 55.0, dt_s=0.1)
    tau = p.heat_capacity_j_per_k / p.ambient_conductance_w_per_k
    rise = 1.0 / p.ambient_conductance_w_per_k
    expected = -tau * np.log(1.0 - (55.0 - p.ambient_c) / rise)
    assert seconds == pytest.approx(expected, abs=0.2)


def test_steady_state_at_1_w_is_above_melting_and_cooling_returns_to_ambient() -> None:
    plant = BeamPlant(3)
    for _ in range(3000):
        plant.step(1.0, plant.params.one_watt_duty)
    t = plant.temperatures_c
    # 1 W over 0.02 W/K -> 50 K above 22 C, less what the ribs leak to the base mount.
    assert 66.0 < t.min() and t.max() < 72.0
    cool(plant, 1800.0)
    assert np.all(plant.temperatures_c < 23.0)
    assert np.all(plant.temperatures_c > plant.params.ambient_c)
    cooling_from_55 = BeamPlant(1)
    cooling_from_55.set_state(temperatures_c=[55.0])
    cool(cooling_from_55, 300.0)
    assert 28.0 < cooling_from_55.temperatures_c[0] < 36.0


def test_neighbour_coupling_is_small_but_present() -> None:
    plant = BeamPlant(5)
    duty = np.zeros(5)
    duty[2] = plant.params.one_watt_duty
    for _ in range(1500):
        plant.step(1.0, duty)
    t = plant.temperatures_c
    assert t[2] > 60.0
    rise_next = t[1] - plant.params.ambient_c
    assert 0.5 < rise_next < 5.0            # ribs isolate: a few kelvin at most
    assert t[0] - plant.params.ambient_c < rise_next  # and it falls off with distance
    assert t[3] == pytest.approx(t[1], abs=0.5)


def test_energy_is_the_sum_of_power_times_dt() -> None:
    plant = BeamPlant(4, seed=3)
    rng = np.random.default_rng(0)
    expected = 0.0
    for _ in range(200):
        duty = rng.uniform(0.0, 1.0, 4)
        dt = float(rng.uniform(0.01, 0.2))
        plant.step(dt, duty)
        expected += float(np.sum(duty * 12.0 ** 2 / 60.0)) * dt
        assert plant.power_w == pytest.approx(duty * 2.4)
    assert plant.energy_j == pytest.approx(expected, rel=1e-12)


def test_q15_duty_equals_the_fraction() -> None:
    a, b = BeamPlant(3), BeamPlant(3)
    for _ in range(100):
        a.step(0.5, np.array([0, 16384, DUTY_Q15_ONE]))
        b.step(0.5, np.array([0.0, 0.5, 1.0]))
    assert np.array_equal(a.temperatures_c, b.temperatures_c)
    assert a.energy_j == pytest.approx(b.energy_j)


@pytest.mark.parametrize("bad", [np.array([-0.1, 0.0]), np.array([0.0, 1.5]),
                                 np.array([0, DUTY_Q15_ONE + 1]), np.array([np.nan, 0.0]),
                                 np.zeros(3)])
def test_bad_duty_is_rejected_with_the_limit(bad: np.ndarray) -> None:
    with pytest.raises(InputError, match="duty"):
        BeamPlant(2).step(0.1, bad)


def test_bad_arguments_name_the_limit() -> None:
    with pytest.raises(InputError, match="n must be"):
        BeamPlant(0)
    with pytest.raises(InputError, match="dt_s"):
        BeamPlant(2).step(0.0, 0.0)
    with pytest.raises(InputError, match="tensions"):
        BeamPlant(2).step(0.1, 0.0, tension_pos_n=-1.0)
    with pytest.raises(InputError, match="heat_capacity"):
        PlantParams(heat_capacity_j_per_k=0.0)
    with pytest.raises(InputError, match="twist_rad"):
        BeamPlant(3, twist_rad=[0.0, 0.1])
    with pytest.raises(InputError, match="bend limit"):
        BeamPlant(2).set_state(kappa_per_m=[0.0, 12.0])


# -- sensing ---------------------------------------------------------------------------------

def test_adc_counts_map_back_to_temperature_within_noise() -> None:
    plant = BeamPlant(6, seed=7)
    temps = np.array([15.0, 22.0, 35.0, 48.0, 60.0, 70.0])
    plant.set_state(temperatures_c=temps)
    reads = np.array([temperature_from_adc(plant.adc_counts()) for _ in range(400)])
    assert reads.shape == (400, 6)
    # Noise of 2 counts is well under half a kelvin at these temperatures...
    assert np.all(np.abs(reads - temps).max(axis=0) < 0.6)
    # ...and averages out (the code-centre read-back is unbiased to ~0.02 K).
    assert np.all(np.abs(reads.mean(axis=0) - temps) < 0.03)
    assert np.all(reads.std(axis=0) > 0.01)  # it is noisy


def test_adc_matches_the_thermistor_module() -> None:
    ntc = thermistor.load()
    temps = np.linspace(0.0, 100.0, 41)
    plant = BeamPlant(41, params=PlantParams(adc_noise_counts=0.0))
    plant.set_state(temperatures_c=temps)
    expected = [ntc.adc_from_temperature(float(t)) for t in temps]
    assert plant.adc_counts().tolist() == expected
    assert adc_ratio_from_temperature(temps) == pytest.approx(
        [ntc.ratio_from_temperature(float(t)) for t in temps], rel=1e-12)
    assert temperature_from_adc(np.array(expected)) == pytest.approx(
        [ntc.temperature_from_adc(c) for c in expected], abs=1e-9)


def test_adc_at_25_c_is_mid_scale() -> None:
    plant = BeamPlant(1, params=PlantParams(adc_noise_counts=0.0))
    plant.set_state(temperatures_c=[25.0])
    assert plant.adc_counts()[0] == 2048  # 10 k NTC against a 10 k pull-up: ratio 1/2


def test_temperature_from_adc_rejects_out_of_range_codes() -> None:
    with pytest.raises(InputError, match="0..4095"):
        temperature_from_adc(np.array([4096]))


# -- modulus ---------------------------------------------------------------------------------

def test_modulus_anchors_and_monotone_fall() -> None:
    p = PlantParams()
    assert float(p.modulus_mpa(22.0)) == pytest.approx(200.0, rel=1e-9)
    assert float(p.modulus_mpa(60.0)) == pytest.approx(2.0, rel=1e-9)
    t = np.linspace(10.0, 80.0, 141)
    e = p.modulus_mpa(t)
    assert np.all(np.diff(e) <= 0.0)
    assert float(p.modulus_mpa(48.0)) == pytest.approx(7.4, rel=0.05)  # gradual, not a step
    assert float(p.modulus_mpa(70.0)) == pytest.approx(2.0)  # melt: casing and foam remain


# -- mechanics -------------------------------------------------------------------------------

def test_no_bending_when_cold_under_load() -> None:
    plant = BeamPlant(5, seed=1)
    plant.hang_weights(pos_kg=0.5)
    cool(plant, 600.0)  # ten minutes at 22 C with the 500 g weight
    assert np.abs(plant.kappa_per_m).max() < 0.005


def test_bends_toward_the_pulling_tendon_when_hot() -> None:
    pos, neg = BeamPlant(5, seed=2), BeamPlant(5, seed=2)
    hold(pos, 55.0, 900.0, tension_pos_n=LOAD_N)
    hold(neg, 55.0, 900.0, tension_neg_n=LOAD_N)
    assert np.all(pos.kappa_per_m > 5.0)
    assert np.all(neg.kappa_per_m < -5.0)
    limit = pos.params.bend_limit_per_m
    assert np.all(np.abs(pos.kappa_per_m) < limit)
    # Settled where the model says from a straight start.
    assert pos.kappa_per_m == pytest.approx(pos.equilibrium_kappa_per_m(
        pos.temperatures_c, LOAD_N), abs=0.05)
    # Positive curvature bends toward +x in the x-z plane (DESIGN.md convention).
    tip = pos.tip_pose()
    assert tip[0, 3] > 0.0 and abs(tip[1, 3]) < 1e-12
    assert neg.tip_pose()[0, 3] < 0.0


def test_equal_tensions_do_not_bend() -> None:
    plant = BeamPlant(3)
    hold(plant, 55.0, 600.0, tension_pos_n=LOAD_N, tension_neg_n=LOAD_N)
    assert np.abs(plant.kappa_per_m).max() < 1e-12


def test_holds_its_curvature_after_cooling_with_the_load_removed() -> None:
    plant = BeamPlant(5, seed=4)
    hold(plant, 52.0, 900.0, tension_pos_n=LOAD_N)
    set_kappa = plant.kappa_per_m
    assert np.all(set_kappa > 2.0)
    cool(plant, 1200.0, tension_pos_n=LOAD_N)        # cool under load: locks
    assert np.all(plant.temperatures_c < 25.0)
    assert plant.kappa_per_m == pytest.approx(set_kappa, abs=0.02 * set_kappa.max())
    locked = plant.kappa_per_m
    cool(plant, 3600.0)                               # load removed, an hour cold
    assert plant.kappa_per_m == pytest.approx(locked, abs=0.01)
    # The other tendon cannot bend it back while cold either.
    cool(plant, 600.0, tension_neg_n=LOAD_N)
    assert plant.kappa_per_m == pytest.approx(locked, abs=0.01)


def test_reheating_without_load_straightens() -> None:
    plant = BeamPlant(3, seed=5)
    plant.set_state(kappa_per_m=[6.0, -4.0, 8.0])
    cool(plant, 600.0)
    assert plant.kappa_per_m == pytest.approx([6.0, -4.0, 8.0], abs=0.01)
    hold(plant, 62.0, 900.0)  # above the melt: the PCL forgets
    assert np.abs(plant.kappa_per_m).max() < 0.05


def test_tip_elements_bend_more_than_base_elements() -> None:
    # Same build for every element (no variation): only the friction profile differs.
    p = PlantParams(stiffness_sigma_common=0.0, stiffness_sigma_direction=0.0,
                    softening_sigma_c=0.0)
    plant = BeamPlant(6, params=p)
    k = plant.equilibrium_kappa_per_m(np.full(6, 48.0), LOAD_N)
    assert np.all(np.diff(k) > 0.0)
    assert k[-1] / k[0] == pytest.approx(1.0 / p.friction_factor_base, rel=0.1)


def test_manufacturing_variation_spans_the_papers_figure_11() -> None:
    # The paper (5 elements, 48 C, 500 g): some bend twice, one five times as much as
    # another. Across 50 simulated five-element beams, most spread >= 2x and some >= 5x.
    spreads = []
    for seed in range(50):
        plant = BeamPlant(5, seed=seed)
        for f_pos, f_neg in ((LOAD_N, 0.0), (0.0, LOAD_N)):
            k = np.abs(plant.equilibrium_kappa_per_m(np.full(5, 48.0), f_pos, f_neg))
            spreads.append(k.max() / k.min())
    spreads_arr = np.array(spreads)
    assert np.mean(spreads_arr >= 2.0) >= 0.75
    assert spreads_arr.max() >= 5.0
    # A ten-element beam of the default seed spans >= 2x in both directions.
    plant = BeamPlant(10)
    for f_pos, f_neg in ((LOAD_N, 0.0), (0.0, LOAD_N)):
        k = np.abs(plant.equilibrium_kappa_per_m(np.full(10, 48.0), f_pos, f_neg))
        assert k.max() / k.min() >= 2.0
    # And the two directions of one element differ (per-direction asymmetry).
    assert not np.allclose(plant.build.stiffness_pos, plant.build.stiffness_neg, rtol=0.05)


def test_same_seed_same_arrays_different_seed_different_build() -> None:
    def run(seed: int) -> tuple[np.ndarray, ...]:
        plant = BeamPlant(8, seed=seed)
        adc = []
        for i in range(300):
            plant.step(0.5, np.linspace(0.1, 0.4, 8), tension_pos_n=LOAD_N if i < 200 else 0.0)
            adc.append(plant.adc_counts())
        return plant.temperatures_c, plant.kappa_per_m, np.array(adc)

    a, b, c = run(11), run(11), run(12)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[2], c[2])
    assert not np.array_equal(BeamPlant(8, seed=11).build.stiffness_pos,
                              BeamPlant(8, seed=12).build.stiffness_pos)


def test_adc_reads_do_not_change_the_build_or_the_physics() -> None:
    a, b = BeamPlant(4, seed=9), BeamPlant(4, seed=9)
    for _ in range(50):
        a.adc_counts()
    for _ in range(300):
        a.step(1.0, 0.4, tension_pos_n=LOAD_N)
        b.step(1.0, 0.4, tension_pos_n=LOAD_N)
    assert np.array_equal(a.kappa_per_m, b.kappa_per_m)


def test_large_steps_are_stable_and_close_to_small_steps() -> None:
    fine, coarse, huge = BeamPlant(10, seed=3), BeamPlant(10, seed=3), BeamPlant(10, seed=3)
    duty = np.linspace(0.2, 0.417, 10)
    for _ in range(6000):
        fine.step(0.01, duty, tension_pos_n=LOAD_N)
    for _ in range(600):
        coarse.step(0.1, duty, tension_pos_n=LOAD_N)
    for _ in range(6):
        huge.step(10.0, duty, tension_pos_n=LOAD_N)
    assert coarse.temperatures_c == pytest.approx(fine.temperatures_c, abs=0.05)
    assert coarse.kappa_per_m == pytest.approx(fine.kappa_per_m, abs=0.05)
    assert huge.temperatures_c == pytest.approx(fine.temperatures_c, abs=1.0)
    for plant in (fine, coarse, huge):
        assert np.all(np.isfinite(plant.kappa_per_m))
        assert np.all(np.abs(plant.kappa_per_m) <= plant.params.bend_limit_per_m)


@settings(max_examples=60, deadline=None)
@given(dt=st.floats(0.001, 30.0), duty=st.floats(0.0, 1.0), f_pos=st.floats(0.0, 50.0),
       f_neg=st.floats(0.0, 50.0), steps=st.integers(1, 40))
def test_any_step_keeps_the_state_bounded(dt: float, duty: float, f_pos: float, f_neg: float,
                                          steps: int) -> None:
    plant = BeamPlant(4, seed=1)
    p = plant.params
    for _ in range(steps):
        plant.step(dt, duty, f_pos, f_neg)
    t = plant.temperatures_c
    hottest = p.ambient_c + p.full_power_w / p.ambient_conductance_w_per_k
    assert np.all(t >= p.ambient_c - 1e-9) and np.all(t <= hottest + 1e-9)
    assert np.all(np.abs(plant.kappa_per_m) <= p.bend_limit_per_m)


def test_tip_pose_uses_the_kinematics_and_the_build_twist() -> None:
    twist = np.array([0.0, 0.3, -0.2])
    plant = BeamPlant(3, twist_rad=twist)
    plant.set_state(kappa_per_m=[2.0, -3.0, 5.0])
    expected = kin.tip_pose([2.0, -3.0, 5.0], twist, 0.05)
    assert np.array_equal(plant.tip_pose(), expected)
    straight = BeamPlant(4)
    assert straight.tip_pose()[:3, 3] == pytest.approx([0.0, 0.0, 4 * 0.05])
    assert straight.frames().shape == (5, 4, 4)


def test_weight_mode_uses_m_g() -> None:
    assert weight_tension_n(0.5) == pytest.approx(0.5 * 9.80665)
    a, b = BeamPlant(2), BeamPlant(2)
    a.hang_weights(neg_kg=0.5)
    for _ in range(300):
        a.step(1.0, 0.4)
        b.step(1.0, 0.4, tension_pos_n=0.0, tension_neg_n=0.5 * 9.80665)
    assert np.array_equal(a.kappa_per_m, b.kappa_per_m)
    assert np.all(a.kappa_per_m < 0.0)
    with pytest.raises(InputError, match="mass"):
        weight_tension_n(-1.0)


def test_the_firmware_pid_holds_a_setpoint_on_the_plant() -> None:
    """The plant through the firmware's own NTC table and PID (default tuning, 1 W cap):
    the loop the simulator closes, without the link. No overshoot worth the name (the PCL
    keeps the curvature of its hottest moment), and the element settles where the model
    says."""
    from robomat.firmware.thermal import Pid, ntc_temperature_c

    plant = BeamPlant(1, seed=0)
    pid = Pid()
    temps = []
    for _ in range(3000):  # 25 min at the firmware's 0.5 s period
        measured = ntc_temperature_c(int(plant.adc_counts()[0]))
        plant.step(0.5, np.array([pid.update(50.0, measured)]), tension_pos_n=LOAD_N)
        temps.append(plant.temperatures_c[0])
    t = np.array(temps)
    assert t.max() < 50.5
    assert np.all(np.abs(t[-600:] - 50.0) < 0.3)
    assert plant.power_w[0] <= 1.0 + 1e-3
    assert plant.kappa_per_m[0] == pytest.approx(
        plant.equilibrium_kappa_per_m([t.max()], LOAD_N)[0], abs=0.05)


def test_reheating_under_load_starts_from_the_frozen_shape() -> None:
    """Documented history dependence: below the melt the crystalline share E_p / E of the
    old shape survives, so a bent element re-heated under load bends further than one
    from straight; after a melt it behaves as new."""
    bent, straight = BeamPlant(1, seed=6), BeamPlant(1, seed=6)
    bent.set_state(kappa_per_m=[4.0])
    for plant in (bent, straight):
        hold(plant, 50.0, 1200.0, tension_pos_n=LOAD_N)
    fresh = straight.equilibrium_kappa_per_m(straight.temperatures_c, LOAD_N)[0]
    assert straight.kappa_per_m[0] == pytest.approx(fresh, abs=0.05)
    assert bent.kappa_per_m[0] > fresh + 1.0
    melted = BeamPlant(1, seed=6)
    melted.set_state(kappa_per_m=[4.0])
    hold(melted, 62.0, 600.0)
    cool(melted, 1200.0)
    hold(melted, 50.0, 1200.0, tension_pos_n=LOAD_N)
    assert melted.kappa_per_m[0] == pytest.approx(straight.kappa_per_m[0], abs=0.05)


# -- sensor failures and thermal spread (the heater's plausibility checks) -------------------

def test_contact_loss_ramps_the_reading_toward_ambient() -> None:
    params = PlantParams(adc_noise_counts=0.0)
    plant, healthy = BeamPlant(3, params=params), BeamPlant(3, params=params)
    for p in (plant, healthy):
        p.set_state(temperatures_c=[50.0, 50.0, 50.0])
    plant.lose_contact(1, start_s=10.0, ramp_s=100.0, final_coupling=0.2)
    amb = params.ambient_c
    coupling = {}
    for k in range(200):
        plant.step(1.0, 0.0)
        healthy.step(1.0, 0.0)
        coupling[k + 1] = plant.sensor_coupling()[1]
    assert (coupling[10], coupling[60], coupling[110], coupling[200]) == pytest.approx(
        (1.0, 0.6, 0.2, 0.2))
    readings_c = temperature_from_adc(plant.adc_counts())
    true_c = plant.temperatures_c
    # elements 0 and 2 read their own temperature; 1 reads amb + c (T - amb) with c = 0.2
    np.testing.assert_allclose(readings_c[[0, 2]], true_c[[0, 2]], atol=0.05)
    assert readings_c[1] == pytest.approx(amb + 0.2 * (true_c[1] - amb), abs=0.05)
    assert true_c[1] - amb > 10.0  # (still warm: the reading is well off)
    # the element itself does not notice: only its sensor moved
    np.testing.assert_array_equal(true_c, healthy.temperatures_c)


def test_frozen_adc_returns_one_code_without_noise() -> None:
    plant = BeamPlant(2, seed=5)  # 2 counts of noise
    plant.freeze_adc(0, at_s=5.0)
    codes = []
    for _ in range(60):
        plant.step(0.5, plant.params.one_watt_duty)
        codes.append(plant.adc_counts())
    c = np.array(codes)
    frozen = c[plant_index_at(5.0):, 0]
    assert np.all(frozen == frozen[0]) and len(frozen) > 40
    assert len(set(c[:, 1])) > 20  # the other element heats and its code moves
    assert len(set(c[:plant_index_at(5.0), 0])) > 3  # element 0 moved before the freeze


def plant_index_at(t_s: float, dt_s: float = 0.5) -> int:
    """Index of the first reading taken at or after t_s (readings after each step)."""
    return round(t_s / dt_s) - 1


def test_sensor_failures_leave_the_noise_stream_alone() -> None:
    healthy = BeamPlant(3, seed=2)
    broken = BeamPlant(3, seed=2)
    broken.freeze_adc(1, at_s=0.0)
    for _ in range(50):
        healthy.step(0.5, 0.3)
        broken.step(0.5, 0.3)
        a, b = healthy.adc_counts(), broken.adc_counts()
        np.testing.assert_array_equal(a[[0, 2]], b[[0, 2]])


def test_sensor_failure_arguments_are_checked() -> None:
    plant = BeamPlant(2)
    with pytest.raises(InputError, match="element"):
        plant.lose_contact(2, 0.0, 10.0)
    with pytest.raises(InputError, match="final_coupling"):
        plant.lose_contact(0, 0.0, 10.0, final_coupling=1.5)
    with pytest.raises(InputError, match="ramp_s"):
        plant.lose_contact(0, 0.0, -1.0)
    with pytest.raises(InputError, match="at_s"):
        plant.freeze_adc(0, float("nan"))


def test_thermal_spread_is_off_by_default_and_seeded_when_set() -> None:
    base = BeamPlant(50, seed=1)
    np.testing.assert_array_equal(base.build.heat_capacity_factor, 1.0)
    np.testing.assert_array_equal(base.build.ambient_conductance_factor, 1.0)
    p = PlantParams(heat_capacity_sigma=0.1, ambient_conductance_sigma=0.05)
    spread = BeamPlant(50, seed=1, params=p)
    # the mechanical build of the seed is unchanged (the thermal factors are drawn last)
    np.testing.assert_array_equal(spread.build.stiffness_pos, base.build.stiffness_pos)
    assert np.std(np.log(spread.build.heat_capacity_factor)) == pytest.approx(0.1, abs=0.03)
    assert np.std(np.log(spread.build.ambient_conductance_factor)) == pytest.approx(0.05,
                                                                                   abs=0.015)
    # a lossier element settles lower at the same power: T - amb = P / G
    one = BeamPlant(1, params=PlantParams(rib_conductance_w_per_k=0.0,
                                          ambient_conductance_sigma=0.3), seed=4)
    for _ in range(3000):
        one.step(1.0, one.params.one_watt_duty)
    g = one.params.ambient_conductance_w_per_k * one.build.ambient_conductance_factor[0]
    assert one.temperatures_c[0] - one.params.ambient_c == pytest.approx(1.0 / g, rel=1e-3)
