"""Heater plausibility beyond Marlin (rm_heater): HEATER_POWER and SENSOR_STUCK, in the C.

Each check is driven with exact inputs through the binding (sample, update at 2 Hz) and
its trip time compared with the documented one (docs/heater.md); the codes are checked
against every other list of fault codes.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robomat.firmware import thermal
from robomat.firmware.thermal import HeaterFault
from robomat.reference import thermistor
from robomat.sim import shape

TH = thermistor.load()
S = 1_000_000
DT_US = 500_000
ROOT = Path(__file__).resolve().parents[1]
# docs/heater.md (test_heater_safety.test_defaults_are_the_documented_ones pins them)
POWER_US = 60 * S
STUCK_US = 30 * S
ONE_WATT = 13653 / 32768


def avg_step(avg: int, value: int) -> int:
    """The firmware's 32 s averages (value << 8), step for step (arithmetic shift)."""
    return avg + (((value << 8) - avg) >> 6)


def implausible(avg_q23: int, temp_c_q8: int, temp_avg_c_q16: int, cfg: object) -> bool:
    """The power model of docs/heater.md in the firmware's integer steps."""
    power_w_q8 = ((avg_q23 >> 8) * cfg.full_power_w_q8) >> 15
    rise_c_q8 = (power_w_q8 * cfg.r_th_c_per_w_q8) >> 8
    avg_c_q8 = temp_avg_c_q16 >> 8
    credit_c_q8 = min(max(temp_c_q8 - avg_c_q8, 0) * cfg.heat_tau_s >> 5, 32767)
    over_c_q8 = avg_c_q8 - cfg.ambient_c_q8 + credit_c_q8
    return rise_c_q8 > ((over_c_q8 * cfg.power_margin_q8) >> 8)


def hold_at(reading_c: float, duty_w: float, seconds: float, target_c: float | None = None,
            wiggle: bool = True
            ) -> tuple[thermal.HeaterSafety, int | None, list[tuple[int, int]]]:
    """A heater whose sensor reads ``reading_c`` (one count of wiggle, as real noise) and
    whose controller asks ``duty_w`` watts; returns it, the fault time and the trace of
    (duty average, temperature, temperature average) after each update."""
    h = thermal.HeaterSafety(0)
    code = TH.adc_from_temperature(reading_c)
    h.sample(code, 0)
    assert h.set_target(target_c if target_c is not None else reading_c - 0.2, 0) == 0
    trace = []
    t = 0
    while t < seconds * S:
        t += DT_US
        h.sample(code + ((t // DT_US) % 2 if wiggle else 0), t)
        h.update(duty_w * ONE_WATT, t)
        trace.append((int(h.struct.duty_avg_q23), int(h.struct.temp_c_q8),
                      int(h.struct.temp_avg_c_q16)))
        if h.fault != HeaterFault.NONE:
            return h, t, trace
    return h, None, trace


def test_power_model_agrees_with_its_documented_form() -> None:
    cfg = thermal.HeaterSafety.default_config()
    # at a 40 C reading: (40 - 18) K * 1.25 / 41.67 K/W = 0.66 W is still plausible
    allowed_w = (40.0 - 18.0) * 1.25 / (10667 / 256)
    assert allowed_w == pytest.approx(0.660, abs=0.001)
    t40 = round(thermal.ntc_temperature_c(TH.adc_from_temperature(40.0)) * 256)
    for watts, expected in ((0.64, False), (0.68, True)):
        avg = round(watts * ONE_WATT * 32768) << 8
        assert implausible(avg, t40, t40 << 8, cfg) is expected  # a steady reading
    # a reading rising 0.05 C/s is 1.6 C above its 32 s average: the heat capacity takes
    # heat_tau / 32 s * 1.6 C = 20 K worth of power more (400 s * 0.05 K/s / 41.67 K/W)
    avg = round(0.9 * ONE_WATT * 32768) << 8
    assert implausible(avg, t40, t40 << 8, cfg)
    assert not implausible(avg, t40, (t40 - round(1.6 * 256)) << 8, cfg)


def test_implausible_power_latches_after_the_documented_time() -> None:
    # The sensor reads 40 C while the heater is asked for 0.70 W (0.66 W is the plausible
    # limit there): the fault comes power_us after the 32 s average crosses the limit.
    h, t_fault, trace = hold_at(40.0, 0.70, 600)
    assert h.fault == HeaterFault.HEATER_POWER
    cfg = h.config
    # replay the average: the last update at which the power was still plausible
    avg, applied, last_plausible_us = 0, 0, 0
    temp_avg = round(thermal.ntc_temperature_c(TH.adc_from_temperature(40.0)) * 256) << 8
    for k, (avg_c, temp_c_q8, temp_avg_c) in enumerate(trace):
        avg = avg_step(avg, applied)
        temp_avg = avg_step(temp_avg, temp_c_q8)
        assert (avg, temp_avg) == (avg_c, temp_avg_c)  # the mirror is exact
        applied = round(0.70 * ONE_WATT * 32768)
        if not implausible(avg, temp_c_q8, temp_avg, cfg):
            last_plausible_us = (k + 1) * DT_US
    # the average needs ~2.2 of its 32 s to reach the limit; the one-count wiggle of the
    # reading earns a little heat-capacity credit on every rising sample, which re-arms it
    assert 60 * S < last_plausible_us < 150 * S
    assert t_fault - last_plausible_us == POWER_US  # 0.5 s updates land on it exactly
    assert h.update(0.4, t_fault + DT_US) == 0.0 and h.pwm_tick(t_fault + DT_US) == 0.0


def test_plausible_power_never_trips() -> None:
    h, t_fault, _ = hold_at(40.0, 0.62, 1800)
    assert t_fault is None and h.fault == HeaterFault.NONE
    # the same power at a reading 4 C lower is implausible: the check is about the reading
    h, t_fault, _ = hold_at(36.0, 0.62, 600)
    assert h.fault == HeaterFault.HEATER_POWER


def test_power_check_waits_for_the_reading_near_the_target() -> None:
    # 20 C below the target: 1 W at 30 C is a heat-up, not a fault (the watch guards it)
    h, t_fault, _ = hold_at(30.0, 1.0, 600, target_c=50.0)
    assert h.fault != HeaterFault.HEATER_POWER  # (the watch trips: the reading never rises)
    assert h.fault == HeaterFault.WATCH


def test_power_fault_latches_until_cleared() -> None:
    h, t_fault, _ = hold_at(40.0, 0.9, 600)
    assert h.fault == HeaterFault.HEATER_POWER
    t = t_fault
    code = TH.adc_from_temperature(40.0)
    for _ in range(120):  # one minute with a plausible request: still latched, still off
        t += DT_US
        h.sample(code, t)
        assert h.update(0.1, t) == 0.0
    assert h.fault == HeaterFault.HEATER_POWER
    assert h.set_target(40.0, t) == -9  # RM_ERR_FAULT
    assert h.clear(t) and h.fault == HeaterFault.NONE and h.target_c == 0.0


def stuck_run(duty_w: float, seconds: float, change_at_s: float | None = None
              ) -> tuple[thermal.HeaterSafety, int | None]:
    """Frozen code at 40 C from t = 0 (target 45: heating); one count of change at
    ``change_at_s``; the controller asks ``duty_w``."""
    h = thermal.HeaterSafety(0)
    code = TH.adc_from_temperature(40.0)
    h.sample(code, 0)
    assert h.set_target(45.0, 0) == 0
    t = 0
    while t < seconds * S:
        t += DT_US
        bump = 1 if change_at_s is not None and t >= change_at_s * S else 0
        h.sample(code + bump, t)
        h.update(duty_w * ONE_WATT, t)
        if h.fault != HeaterFault.NONE:
            return h, t
    return h, None


def test_stuck_sensor_latches_after_the_documented_time() -> None:
    h, t_fault = stuck_run(0.6, 120)
    assert h.fault == HeaterFault.SENSOR_STUCK and t_fault == STUCK_US
    assert h.pwm_tick(t_fault + 1) == 0.0
    # a one-count change re-arms it: 30 s from the change
    h, t_fault = stuck_run(0.6, 120, change_at_s=20.0)
    assert h.fault == HeaterFault.SENSOR_STUCK and t_fault == 20 * S + STUCK_US


def test_stuck_check_needs_the_heater_driving_hard() -> None:
    # 0.49 W is below the 0.5 W "drives hard" threshold: a frozen code is not flagged
    h, t_fault = stuck_run(0.49, 170)  # (at 180 s the watch would see no rise)
    assert t_fault is None and h.fault == HeaterFault.NONE
    # a light phase re-arms the timer: 20 s hard, one light update, then hard again
    h = thermal.HeaterSafety(0)
    code = TH.adc_from_temperature(40.0)
    h.sample(code, 0)
    h.set_target(45.0, 0)
    t = 0
    while h.fault == HeaterFault.NONE and t < 120 * S:
        t += DT_US
        h.sample(code, t)
        h.update((0.2 if t == 20 * S else 0.8) * ONE_WATT, t)
    assert h.fault == HeaterFault.SENSOR_STUCK and t == 20 * S + STUCK_US


@pytest.mark.parametrize("field,value", [("power_margin_q8", 255), ("power_margin_q8", 1025),
                                         ("heat_tau_s", 4097), ("r_th_c_per_w_q8", 0),
                                         ("full_power_w_q8", -1), ("stuck_duty_q15", 0),
                                         ("power_us", 0), ("stuck_us", 2**31)])
def test_bad_plausibility_config_rejected(field: str, value: int) -> None:
    cfg = thermal.HeaterSafety.default_config()
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match="RM_ERR_INVAL"):
        thermal.HeaterSafety(0, cfg)


def test_every_list_of_fault_codes_agrees() -> None:
    """The codes are listed in the C enum, thermal.HeaterFault, sim.shape.FAULT_NAMES and
    (the node's) shared/protocol.json: they share FAULT_REPORT.code and the 16 bits of
    TELEMETRY.faults, so they must agree and never collide."""
    _, lib = thermal._lib()
    for fault in HeaterFault:
        assert getattr(lib, f"RM_HEATER_FAULT_{fault.name}") == fault.value
    spec = json.loads((ROOT / "shared" / "protocol.json").read_text())
    node_codes = set(spec["enums"]["node_fault"]["values"].values())
    heater_codes = {f.value for f in HeaterFault if f != HeaterFault.NONE}
    assert not heater_codes & node_codes
    assert max(heater_codes | node_codes) < 16
    assert set(shape.FAULT_NAMES) == heater_codes | node_codes
    assert (HeaterFault.HEATER_POWER, HeaterFault.SENSOR_STUCK) == (10, 11)  # docs/heater.md
