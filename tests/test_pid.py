"""The heater PID (fixed point, C) on the lumped thermal model of one element."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from robomat.firmware import thermal
from robomat.reference import thermistor
from robomat.reference.thermistor import LumpedElement

TH = thermistor.load()
DT_S = 0.5
DT_US = 500_000
DUTY_MAX_1W = 13653


def closed_loop(setpoint_c: float, element: LumpedElement, minutes: float,
                pid: thermal.Pid | None = None) -> tuple[list[float], list[int]]:
    """Run sensor -> ADC -> firmware NTC -> firmware PID -> plant; temps and duties (Q15)."""
    pid = pid or thermal.Pid()
    _, lib = thermal._lib()
    target_q8 = round(setpoint_c * 256)
    temps, duties = [], []
    for _ in range(int(minutes * 60 / DT_S)):
        temp_q8 = lib.rm_ntc_temp_c_q8(TH.adc_from_temperature(element.temp_c))
        duty_q15 = pid.update_q(target_q8, temp_q8)
        duties.append(duty_q15)
        temps.append(element.step(duty_q15 / 32768, DT_S))
    return temps, duties


def test_power_limit_is_one_watt_on_a_12_v_rail() -> None:
    _, lib = thermal._lib()
    element = LumpedElement()
    assert element.full_power_w == pytest.approx(2.4)
    assert lib.RM_PID_DUTY_MAX_1W_Q15 == DUTY_MAX_1W
    assert DUTY_MAX_1W / 32768 * element.full_power_w == pytest.approx(1.0, abs=1e-4)


def test_default_gains_match_the_documented_tuning() -> None:
    derived = thermal.Pid.from_gains(thermal.PidGains()).struct.cfg
    default = thermal.Pid().struct.cfg
    for field in ("kp_q24", "ki_q24", "kd_q24", "d_alpha_q15", "duty_max_q15", "band_c_q8"):
        assert getattr(derived, field) == getattr(default, field), field


def full_power_minutes(element: LumpedElement, temp_c: float) -> float:
    """What physics allows: minutes for 1 W to take the element from ambient to temp_c."""
    rise = element.r_th_k_per_w * 1.0
    tau_s = element.r_th_k_per_w * element.heat_capacity_j_per_k
    return -tau_s * math.log(1.0 - (temp_c - element.ambient_c) / rise) / 60


@given(setpoint=st.floats(35.0, 60.0), heat_capacity=st.floats(10.0, 20.0),
       r_th=st.floats(45.0, 60.0), ambient=st.floats(18.0, 25.0))
@settings(max_examples=40, deadline=None)
def test_settles_within_1_c_with_overshoot_under_3_c(setpoint: float, heat_capacity: float,
                                                      r_th: float, ambient: float) -> None:
    element = LumpedElement(heat_capacity, r_th, ambient)
    # the 1 W element must be able to get there with some headroom
    assume(ambient + 1.0 * r_th >= setpoint + 5.0)
    # settled = within 1 C from 5 minutes after full power alone could be there (the grid
    # in docs/heater.md measures at most 2 minutes) through 10 more minutes
    t_settle = full_power_minutes(element, setpoint - 1.0) + 5.0
    temps, duties = closed_loop(setpoint, element, minutes=t_settle + 10.0)
    assert max(temps) - setpoint < 3.0
    settled = temps[int(t_settle * 60 / DT_S):]
    assert max(abs(t - setpoint) for t in settled) < 1.0
    assert max(duties) <= DUTY_MAX_1W and min(duties) >= 0


def test_nominal_heat_up_numbers() -> None:
    """The figures docs/heater.md quotes for the nominal element (15 J/K, 50 K/W, 25 C)."""
    temps, _ = closed_loop(60.0, LumpedElement(), minutes=45)
    overshoot = max(temps) - 60.0
    last_out = max(i for i, t in enumerate(temps) if abs(t - 60.0) > 1.0)
    settle_min = (last_out + 1) * DT_S / 60
    print(f"nominal 25->60 C: overshoot {overshoot:.2f} C, within 1 C after {settle_min:.1f} min")
    assert overshoot < 1.0
    assert 12.0 < settle_min < 20.0  # open loop at 1 W needs 14.2 min to reach 59 C


def test_bang_bang_outside_the_band_and_off_without_target() -> None:
    pid = thermal.Pid()
    assert pid.update(60.0, 40.0) == pytest.approx(DUTY_MAX_1W / 32768)  # 20 C below
    assert pid.update(40.0, 60.0) == 0.0  # 20 C above
    assert pid.update(0.0, 20.0) == 0.0  # target 0 = off
    assert pid.integral == 0.0


def test_derivative_is_on_the_measurement_no_setpoint_kick() -> None:
    pid = thermal.Pid()
    for _ in range(100):
        assert pid.update(50.0, 50.0) == 0.0
    after = pid.update(52.0, 50.0)  # setpoint step, measurement unchanged
    kp = pid.struct.cfg.kp_q24 / (1 << 24)
    # derivative on the error would add Kd * 2 C / sample = 8 duty here (pinned at 1 W)
    assert pid.struct.d_duty_q24 == 0
    assert after == pytest.approx(kp * 2.0 + pid.integral, abs=2 / 32768)
    assert after < DUTY_MAX_1W / 32768


def test_derivative_low_pass_damps_a_one_count_step() -> None:
    pid = thermal.Pid()
    for _ in range(50):
        pid.update(50.0, 50.0)
    step = 0.043  # one ADC count near 60 C
    raw_kick = pid.struct.cfg.kd_q24 / (1 << 24) * step
    pid.update(50.0, 50.0 + step)
    # unfiltered the D term would be kd * step (~0.17 duty); the filter passes
    # alpha = dt / (Tf + dt) = 0.0476 of it in the first sample
    assert 0.04 * raw_kick < pid.struct.d_duty_q24 / (1 << 24) < 0.055 * raw_kick


def test_integral_is_clamped_and_recovers_without_windup() -> None:
    # A draft makes 55 C unreachable (max ~ 25 + 1 W * 25 K/W = 50 C): the error stays
    # ~5 C, inside the PID band, with the output pinned at the power limit for 30 minutes.
    element = LumpedElement(15.0, 25.0, 25.0)
    pid = thermal.Pid()
    temps, duties = closed_loop(55.0, element, minutes=30, pid=pid)
    assert temps[-1] < 50.5 and pid.struct.in_band == 1
    assert duties[-1] == DUTY_MAX_1W
    # P alone (0.1/C * 5 C) already asks for more than 1 W, so conditional integration
    # holds I where it was (0): it must not creep toward the clamp
    assert 0.0 <= pid.integral < 0.005
    # The draft stops: with a wound-up integral this would overshoot by many degrees
    element.r_th_k_per_w = 50.0
    temps, _ = closed_loop(55.0, element, minutes=30, pid=pid)
    print(f"after the draft: peak {max(temps) - 55.0:+.2f} C, end {temps[-1] - 55.0:+.2f} C")
    assert max(temps) < 55.0 + 3.0
    assert abs(temps[-1] - 55.0) < 1.0


def test_invalid_config_rejected() -> None:
    with pytest.raises(ValueError, match="ti_s"):
        thermal.Pid.from_gains(thermal.PidGains(ti_s=0.0))
    ffi, lib = thermal._lib()
    cfg = ffi.new("rm_pid_config_t *")
    lib.rm_pid_config_default(cfg)
    cfg.d_alpha_q15 = 0
    with pytest.raises(ValueError, match="alpha_q15=0"):
        thermal.Pid(cfg[0])


# -- many independent contexts --------------------------------------------------------------

N_CONTEXTS = 1000
N_STEPS = 120


def _scenario(i: int) -> tuple[float, LumpedElement, int]:
    """Context i: its own setpoint, element, and (for some) a sensor that opens at a step."""
    setpoint = 30.0 + (i % 35)
    element = LumpedElement(10.0 + (i % 11), 45.0 + (i % 7) * 2.0, 20.0 + (i % 5),
                            temp_c=20.0 + (i % 13))
    open_at = 30 + i % 80 if i % 7 == 0 else -1
    return setpoint, element, open_at


def _step(lib, pid, heater, element: LumpedElement, setpoint: float, open_at: int,
          k: int) -> tuple[int, int, int, int]:
    now = k * DT_US
    if k == 0:
        lib.rm_heater_set_target(heater, round(setpoint * 256), now)
    adc = 4095 if 0 <= open_at <= k else TH.adc_from_temperature(element.temp_c)
    lib.rm_heater_sample(heater, adc, now)
    duty = lib.rm_pid_update(pid, lib.rm_heater_target_c_q8(heater),
                             lib.rm_heater_temp_c_q8(heater))
    duty = lib.rm_heater_update(heater, duty, now)
    element.step(duty / 32768, DT_S)
    return duty, heater.fault, pid.i_duty_q24, heater.temp_c_q8


def test_thousand_contexts_do_not_interfere() -> None:
    ffi, lib = thermal._lib()
    pid_cfg = ffi.new("rm_pid_config_t *")
    heat_cfg = ffi.new("rm_heater_config_t *")
    lib.rm_pid_config_default(pid_cfg)
    lib.rm_heater_config_default(heat_cfg)

    # reference: each context alone, one after the other, in a fresh struct
    expected = []
    for i in range(N_CONTEXTS):
        pid, heater = ffi.new("rm_pid_t *"), ffi.new("rm_heater_t *")
        assert lib.rm_pid_init(pid, pid_cfg) == 0 and lib.rm_heater_init(heater, heat_cfg, 0) == 0
        setpoint, element, open_at = _scenario(i)
        expected.append([_step(lib, pid, heater, element, setpoint, open_at, k)
                         for k in range(N_STEPS)])

    # all of them in two arrays, stepped in a different random order every step
    pids = ffi.new(f"rm_pid_t[{N_CONTEXTS}]")
    heaters = ffi.new(f"rm_heater_t[{N_CONTEXTS}]")
    scenarios = [_scenario(i) for i in range(N_CONTEXTS)]
    for i in range(N_CONTEXTS):
        assert lib.rm_pid_init(pids + i, pid_cfg) == 0
        assert lib.rm_heater_init(heaters + i, heat_cfg, 0) == 0
    got: list[list[tuple[int, int, int, int]]] = [[] for _ in range(N_CONTEXTS)]
    order = list(range(N_CONTEXTS))
    rng = random.Random(3)
    for k in range(N_STEPS):
        rng.shuffle(order)
        for i in order:
            setpoint, element, open_at = scenarios[i]
            got[i].append(_step(lib, pids + i, heaters + i, element, setpoint, open_at, k))

    assert got == expected
    # and the runs really differ from each other (the comparison is not vacuous)
    assert len({tuple(run) for run in expected}) > N_CONTEXTS // 2
    assert sum(1 for run in expected if max(step[0] for step in run) > 0) > N_CONTEXTS // 2
    faults = sum(1 for run in expected if run[-1][1] == thermal.HeaterFault.SENSOR_OPEN)
    assert faults == len([i for i in range(N_CONTEXTS) if i % 7 == 0 and 30 + i % 80 < N_STEPS])
