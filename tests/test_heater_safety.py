"""Heater safety (C state machine): every fault turns the heater off in time and latches.

The rig runs the firmware's control loop the way a node does (sample -> PID -> safety
update every 0.5 s) and the PWM timer's tick every 100 ms, on the lumped element model;
faults are injected into the sensor, the heater or the loop itself. Its ADC has +-1 count
of noise, as a real one does (a reading that never moves while the heater drives hard is
the SENSOR_STUCK fault); ``frozen`` freezes it.
"""

from __future__ import annotations

import random

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from robomat.firmware import thermal
from robomat.firmware.thermal import HeaterFault
from robomat.reference import thermistor
from robomat.reference.thermistor import LumpedElement

TH = thermistor.load()
TICK_US = 100_000
TICKS_PER_UPDATE = 5  # control period 0.5 s
DT_US = TICK_US * TICKS_PER_UPDATE
S = 1_000_000

# The documented defaults (docs/heater.md); test_defaults_are_the_documented_ones checks
# the firmware agrees. (Plain numbers, so collecting this file does not build the library.)
WATCH_US = 180 * S
WATCH_INCREASE_C = 2.0
RUNAWAY_US = 120 * S
HYST_C = 3.0
STALE_US = 2 * S
DEADLINE_US = 3 * S
MAXTEMP_C = 75.0
MAX_TARGET_C = 65.0
DUTY_MAX = 13653 / 32768  # 1 W from a 12 V rail into 60 ohm
# plausibility (beyond Marlin)
AMBIENT_EST_C = 18.0
R_TH_C_PER_W = 10667 / 256  # 41.67 K/W
FULL_POWER_W = 614 / 256  # 2.40 W
POWER_MARGIN = 1.25
POWER_US = 60 * S
STUCK_DUTY = 6827 / 32768  # 0.5 W
STUCK_US = 30 * S
AVG_SAMPLES = 64  # the power check's duty average: 2^6 updates, 32 s


class Rig:
    """One element, its firmware loop, and switches to break things."""

    def __init__(self, element: LumpedElement | None = None, start_us: int = 0,
                 noise_counts: int = 1, seed: int = 0, config: object = None) -> None:
        self.element = element or LumpedElement()
        self.t0 = start_us
        self.now = start_us  # unwrapped; the binding wraps to uint32
        self.heater = thermal.HeaterSafety(start_us, config)
        self.pid = thermal.Pid()
        self.adc_override: int | None = None  # the sensor reads this (plus the noise)
        self.frozen: int | None = None  # the ADC returns exactly this code
        self.sampling = True  # the ADC delivers new samples
        self.looping = True  # the control loop runs
        self.heater_works = True  # power reaches the nichrome
        self.noise = noise_counts
        self.rng = random.Random(seed)
        self.applied: list[tuple[int, float]] = []  # (time us since start, duty)
        self.ticks = 0

    def adc(self) -> int:
        if self.frozen is not None:
            return self.frozen
        if self.adc_override is not None:
            code = self.adc_override
        else:
            code = TH.adc_from_temperature(self.element.temp_c)
        if self.noise:
            code += self.rng.randint(-self.noise, self.noise)
        return min(max(code, 0), 4095)

    def tick(self) -> float:
        """100 ms: the control loop every 5th tick, then the PWM timer's view."""
        self.now += TICK_US
        self.ticks += 1
        if self.looping and self.ticks % TICKS_PER_UPDATE == 0:
            if self.sampling:
                self.heater.sample(self.adc(), self.now)
            duty = self.pid.update_q(round(self.heater.target_c * 256),
                                     round(self.heater.temperature_c * 256))
            self.heater.update_q(duty, self.now)
        duty = self.heater.pwm_tick(self.now)
        self.applied.append((self.now - self.t0, duty))
        self.element.step(duty if self.heater_works else 0.0, TICK_US / S)
        return duty

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * S / TICK_US)):
            self.tick()

    def run_until_fault(self, max_seconds: float) -> int:
        """Run until a fault latches; its time (us since start)."""
        for _ in range(round(max_seconds * S / TICK_US)):
            self.tick()
            if self.heater.fault != HeaterFault.NONE:
                return self.now - self.t0
        raise AssertionError(f"no fault within {max_seconds} s")

    def set_target(self, target_c: float) -> int:
        return self.heater.set_target(target_c, self.now)

    def elapsed(self) -> int:
        return self.now - self.t0

    def assert_off_since(self, t_us: int) -> None:
        assert all(duty == 0.0 for t, duty in self.applied if t >= t_us)


def test_fault_codes_agree_with_the_c_enum() -> None:
    _, lib = thermal._lib()
    for fault in HeaterFault:
        assert getattr(lib, f"RM_HEATER_FAULT_{fault.name}") == fault.value


def test_defaults_are_the_documented_ones() -> None:
    cfg = thermal.HeaterSafety.default_config()
    assert (cfg.maxtemp_c_q8 / 256, cfg.max_target_c_q8 / 256) == (MAXTEMP_C, MAX_TARGET_C)
    assert (cfg.watch_period_us, cfg.watch_increase_c_q8 / 256) == (WATCH_US, WATCH_INCREASE_C)
    assert (cfg.runaway_period_us, cfg.hysteresis_c_q8 / 256) == (RUNAWAY_US, HYST_C)
    assert (cfg.stale_us, cfg.max_duration_us) == (STALE_US, DEADLINE_US)
    assert cfg.duty_max_q15 / 32768 == DUTY_MAX
    assert (cfg.ambient_c_q8 / 256, cfg.r_th_c_per_w_q8 / 256) == (AMBIENT_EST_C, R_TH_C_PER_W)
    assert (cfg.full_power_w_q8 / 256, cfg.power_margin_q8 / 256) == (FULL_POWER_W, POWER_MARGIN)
    assert (cfg.power_us, cfg.stuck_duty_q15 / 32768, cfg.stuck_us) == (POWER_US, STUCK_DUTY,
                                                                        STUCK_US)
    # the model's own numbers: 1 W is the cap, and 12 V into 60 ohm is 2.4 W
    assert FULL_POWER_W * DUTY_MAX == pytest.approx(1.0, abs=0.002)


def heated_to(setpoint: float, start_us: int = 0, config: object = None) -> Rig:
    """A rig already at its setpoint, past first heating (runaway check armed)."""
    rig = Rig(LumpedElement(temp_c=setpoint + 0.2), start_us=start_us, config=config)
    rig.run(1.0)
    assert rig.set_target(setpoint) == 0
    rig.run(30.0)
    assert rig.heater.struct.tr_state == 2 and rig.heater.fault == HeaterFault.NONE
    return rig


def no_power_check() -> object:
    """The default config with the power check out of reach (a test of another check)."""
    cfg = thermal.HeaterSafety.default_config()
    cfg.r_th_c_per_w_q8 = 1  # 1/256 K/W: no power looks like more than a hair of rise
    return cfg


# HEATER_POWER needs a reading held near the target by too much power (contact loss):
# tests/test_heater_plausibility.py and tests/test_heater_sim.py
FAULTS = ["maxtemp", "open", "short", "stale", "deadline", "watch", "runaway", "stuck"]


@given(kind=st.sampled_from(FAULTS), setpoint=st.floats(35.0, 60.0),
       inject_s=st.floats(0.0, 20.0), start_us=st.integers(0, 2**32 - 1))
@settings(max_examples=70, deadline=None)
def test_each_fault_turns_the_heater_off_in_time_and_latches(
        kind: str, setpoint: float, inject_s: float, start_us: int) -> None:
    if kind == "watch":
        rig = Rig(LumpedElement(temp_c=25.0), start_us=start_us)
        rig.run(inject_s)
        rig.heater_works = False  # the nichrome is open: nothing heats
        assert rig.set_target(setpoint) == 0
        t_set = rig.elapsed()
        t_fault = rig.run_until_fault(WATCH_US / S + 5)
        # the watch starts at the first update after the setpoint (<= one period)
        assert t_set + WATCH_US <= t_fault <= t_set + DT_US + WATCH_US + DT_US
        rig.heater_works = True
        cause_persists = False
    else:
        rig = heated_to(setpoint, start_us)
        rig.run(inject_s)
        t_inject = rig.elapsed()
        if kind == "maxtemp":
            rig.adc_override = TH.adc_from_temperature(MAXTEMP_C + 1.0)
            limit = DT_US  # the next sample latches it
        elif kind == "open":
            rig.adc_override = 4095
            limit = DT_US
        elif kind == "short":
            rig.adc_override = 3
            limit = DT_US
        elif kind == "stale":
            rig.sampling = False
            limit = STALE_US + DT_US
        elif kind == "deadline":
            rig.looping = False
            limit = DEADLINE_US + DT_US
        elif kind == "runaway":  # the thermistor falls off the element and reads the room
            rig.adc_override = TH.adc_from_temperature(rig.element.ambient_c)
            limit = RUNAWAY_US + DT_US
        else:  # stuck: the ADC freezes on a code 2 C below the target (inside hysteresis)
            rig.frozen = TH.adc_from_temperature(setpoint - 2.0)
            limit = STUCK_US + DT_US
        if kind == "deadline":
            # the tick keeps the duty until the deadline, then forces 0 at once
            while rig.tick() != 0.0 or rig.heater.struct.duty_q15 == 0:
                assert rig.elapsed() - t_inject <= limit
            t_off = rig.elapsed()
            assert t_off - t_inject > DEADLINE_US - DT_US
            rig.looping = True
            rig.run(1.0)
            t_fault = t_off
        else:
            t_fault = rig.run_until_fault(limit / S + 1)
            t_off = t_fault
        assert t_fault - t_inject <= limit
        # watch, runaway, deadline, power, stuck: nothing observable persists at a clear
        cause_persists = kind in ("maxtemp", "open", "short", "stale")
    assert rig.heater.fault == HeaterFault[{
        "maxtemp": "MAXTEMP", "open": "SENSOR_OPEN", "short": "SENSOR_SHORT",
        "stale": "SENSOR_STALE", "deadline": "DEADLINE", "watch": "WATCH",
        "runaway": "RUNAWAY", "stuck": "SENSOR_STUCK"}[kind]]
    t_off = t_fault if kind != "deadline" else t_off
    rig.run(5.0)
    rig.assert_off_since(t_off)
    if cause_persists:
        assert not rig.heater.clear(rig.now)
        assert rig.set_target(setpoint) == -9  # RM_ERR_FAULT
        rig.run(5.0)
        rig.assert_off_since(t_off)
    # cause removed: the fault still latches until the explicit clear
    rig.adc_override = None
    rig.frozen = None
    rig.sampling = True
    rig.run(5.0)
    rig.assert_off_since(t_off)
    assert rig.heater.fault != HeaterFault.NONE
    assert rig.heater.clear(rig.now)
    assert rig.heater.fault == HeaterFault.NONE and rig.heater.target_c == 0.0
    rig.run(5.0)
    rig.assert_off_since(t_off)  # clear does not restart heating by itself
    rig.pid.reset()
    assert rig.set_target(setpoint) == 0
    rig.run(2.0)
    assert any(duty > 0 for _, duty in rig.applied[-10:]) or rig.element.temp_c > setpoint


@given(setpoint=st.floats(35.0, 65.0), heat_capacity=st.floats(10.0, 20.0),
       r_th=st.floats(45.0, 60.0), ambient=st.floats(18.0, 25.0), seed=st.integers(0, 99))
@settings(max_examples=25, deadline=None)
def test_no_false_alarm_on_a_healthy_heat_up(setpoint: float, heat_capacity: float,
                                             r_th: float, ambient: float, seed: int) -> None:
    # the watch's assumption (docs/heater.md): 1 W reaches at least setpoint + 10 C
    assume(ambient + 1.0 * r_th >= setpoint + 10.0)
    rig = Rig(LumpedElement(heat_capacity, r_th, ambient), noise_counts=1, seed=seed)
    rig.run(1.0)
    assert rig.set_target(setpoint) == 0
    rig.run(35 * 60)
    assert rig.heater.fault == HeaterFault.NONE
    assert abs(rig.element.temp_c - setpoint) < 1.0


def test_watch_rearms_while_far_below_and_catches_a_stall() -> None:
    # heats normally for 5 minutes, then the heater dies half way up
    rig = Rig(LumpedElement(temp_c=25.0))
    rig.run(1.0)
    rig.set_target(60.0)
    rig.run(300.0)
    assert rig.heater.fault == HeaterFault.NONE and rig.element.temp_c > 40.0
    rig.heater_works = False
    t_dead = rig.elapsed()
    t_fault = rig.run_until_fault(2 * WATCH_US / S + 5)
    assert rig.heater.fault == HeaterFault.WATCH
    assert t_fault - t_dead <= 2 * WATCH_US + DT_US  # the armed period may have just begun


def test_setpoint_before_the_first_sample_still_arms_the_watch() -> None:
    h = thermal.HeaterSafety(0)
    assert h.set_target(60.0, 0) == 0
    assert h.update(0.4, 100_000) == 0.0  # no sample yet: off
    t = 200_000
    while h.fault == HeaterFault.NONE and t < WATCH_US + 5 * S:
        h.sample(TH.adc_from_temperature(25.0) + (t // DT_US) % 2, t)  # never warms (noisy)
        h.update(0.4, t)
        t += DT_US
    assert h.fault == HeaterFault.WATCH
    assert WATCH_US <= t - DT_US <= WATCH_US + 2 * DT_US


def test_first_heating_stays_guarded_in_the_last_degrees() -> None:
    # Within 5 C of the target the watch stops re-arming, and the target is not reached
    # yet (no runaway timer): Marlin's unguarded window. The thermistor falls off there.
    rig = Rig(LumpedElement())
    rig.run(1.0)
    rig.set_target(60.0)
    while rig.heater.temperature_c < 56.0:
        rig.run(1.0)
    assert rig.heater.struct.tr_state == 1 and rig.heater.struct.watch_armed == 0
    rig.adc_override = TH.adc_from_temperature(25.0)
    t0 = rig.elapsed()
    t_fault = rig.run_until_fault(WATCH_US / S + 2)
    assert rig.heater.fault == HeaterFault.WATCH
    assert t_fault - t0 <= WATCH_US + 2 * DT_US


def test_runaway_timer_rearms_while_near_target() -> None:
    # (2 C low at 1 W for 4 min is what the power check catches: off for this test)
    rig = heated_to(50.0, config=no_power_check())
    # a sensor that reads 2 C low (inside the hysteresis) for longer than the period: fine
    rig.adc_override = TH.adc_from_temperature(48.0)
    rig.run(RUNAWAY_US / S * 2)
    assert rig.heater.fault == HeaterFault.NONE
    # 4 C low: outside the hysteresis -> runaway after one period
    rig.adc_override = TH.adc_from_temperature(46.0)
    t0 = rig.elapsed()
    t_fault = rig.run_until_fault(RUNAWAY_US / S + 2)
    assert rig.heater.fault == HeaterFault.RUNAWAY
    assert RUNAWAY_US - DT_US <= t_fault - t0 <= RUNAWAY_US + DT_US


def test_maxtemp_is_immediate_even_with_the_heater_off() -> None:
    rig = Rig(LumpedElement(temp_c=30.0), noise_counts=0)  # heater off: nothing is stuck
    rig.run(2.0)
    rig.adc_override = TH.adc_from_temperature(MAXTEMP_C + 0.1)
    rig.run(0.5)
    assert rig.heater.fault == HeaterFault.MAXTEMP
    rig.adc_override = TH.adc_from_temperature(MAXTEMP_C - 0.5)  # just below: clear works
    rig.run(0.5)
    assert rig.heater.clear(rig.now)


def test_setpoint_limits_and_power_clamp() -> None:
    h = thermal.HeaterSafety(0)
    h.sample(TH.adc_from_temperature(25.0), 0)
    assert h.set_target(65.5, 0) == -2 and h.target_c == 0.0  # RM_ERR_RANGE, unchanged
    assert h.set_target(-1.0, 0) == -2
    assert h.set_target(65.0, 0) == 0 and h.target_c == 65.0
    assert h.update(0.9, 1000) == pytest.approx(DUTY_MAX, abs=1e-9)  # the 1 W cap
    assert h.update(-0.5, 2000) == 0.0
    assert h.set_target(0.0, 3000) == 0
    assert h.update(0.3, 4000) == 0.0  # off means off, whatever the PID asks


def test_clear_needs_a_fresh_sample() -> None:
    h = thermal.HeaterSafety(0)
    h.sample(4095, 0)
    assert h.fault == HeaterFault.SENSOR_OPEN
    h.sample(TH.adc_from_temperature(25.0), 1 * S)
    assert not h.clear(1 * S + STALE_US + 1)  # the good sample is stale by now
    h.sample(TH.adc_from_temperature(25.0), 4 * S)
    assert h.clear(4 * S + 1000)


def test_first_cause_is_the_one_reported() -> None:
    h = thermal.HeaterSafety(0)
    h.sample(3, 0)  # short
    h.sample(4095, 1000)  # then open
    h.update(0.2, 2000)
    assert h.fault == HeaterFault.SENSOR_SHORT


def test_no_sample_at_all_is_stale() -> None:
    h = thermal.HeaterSafety(0)
    assert h.update(0.2, STALE_US) == 0.0 and h.fault == HeaterFault.NONE
    h.update(0.2, STALE_US + 1)
    assert h.fault == HeaterFault.SENSOR_STALE


def test_time_wraps_safely() -> None:
    start = 2**32 - 10 * S  # the microsecond counter wraps 10 s into the run
    rig = heated_to(45.0, start_us=start)
    rig.run(60.0)
    assert rig.heater.fault == HeaterFault.NONE
    assert rig.heater.pwm_tick(rig.now) > 0.0


@pytest.mark.parametrize("field,value", [("watch_period_us", 0), ("stale_us", 2**31),
                                         ("maxtemp_c_q8", 65 * 256),
                                         ("hysteresis_c_q8", 0)])
def test_bad_config_rejected(field: str, value: int) -> None:
    cfg = thermal.HeaterSafety.default_config()
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match="RM_ERR_INVAL"):
        thermal.HeaterSafety(0, cfg)


# -- the same C under AddressSanitizer and UndefinedBehaviorSanitizer ----------------------

EXTREMES_SCRIPT = r"""
import random
from robomat import _native
m = _native.load()
ffi, lib = m.ffi, m.lib
rng = random.Random(7)
I16 = [-32768, -32767, -1, 0, 1, 32767]
for n in range(0, 65536, 7):
    lib.rm_ntc_temp_c_q8(n); lib.rm_ntc_check(n)
cfg = ffi.new("rm_pid_config_t *")
pid = ffi.new("rm_pid_t *")
for trial in range(300):
    lib.rm_pid_config_default(cfg)
    cfg.kp_q24 = rng.choice([0, 1, 1 << 24, 2**31 - 1])
    cfg.ki_q24 = rng.choice([0, 1, 1 << 20, 2**31 - 1])
    cfg.kd_q24 = rng.choice([0, 1, 1 << 26, 2**31 - 1])
    cfg.d_alpha_q15 = rng.choice([1, 1560, 32767])
    cfg.duty_max_q15 = rng.choice([0, 13653, 32767])
    cfg.band_c_q8 = rng.choice(I16)
    assert lib.rm_pid_init(pid, cfg) == 0
    for _ in range(50):
        d = lib.rm_pid_update(pid, rng.choice(I16 + [rng.randint(-32768, 32767)]),
                              rng.choice(I16 + [rng.randint(-32768, 32767)]))
        assert 0 <= d <= cfg.duty_max_q15
hcfg = ffi.new("rm_heater_config_t *")
h = ffi.new("rm_heater_t *")
for trial in range(300):
    lib.rm_heater_config_default(hcfg)
    now = rng.randint(0, 2**32 - 1)
    assert lib.rm_heater_init(h, hcfg, now) == 0
    for _ in range(60):
        now = (now + rng.choice([0, 1, 500000, 2**31 - 1, 2**31, 2**32 - 1])) % 2**32
        op = rng.randrange(5)
        if op == 0:
            lib.rm_heater_set_target(h, rng.choice(I16 + [60 * 256]), now)
        elif op == 1:
            lib.rm_heater_sample(h, rng.choice([0, 159, 160, 1000, 3740, 3741, 65535]), now)
        elif op == 2:
            assert 0 <= lib.rm_heater_update(h, rng.choice(I16), now) <= hcfg.duty_max_q15
        elif op == 3:
            assert 0 <= lib.rm_heater_pwm_tick(h, now) <= hcfg.duty_max_q15
        else:
            lib.rm_heater_clear(h, now)
cal = ffi.new("rm_calib_t *")
lib.rm_calib_init(cal)
temps = ffi.new("int16_t[16]")
kappas = ffi.new("int16_t[16]")
out = ffi.new("int16_t *")
for trial in range(2000):
    n = rng.randint(0, 16)
    t = sorted(rng.randint(20 * 256, 65 * 256) for _ in range(n))
    k = sorted(rng.randint(0, 20 * 1024) for _ in range(n))
    sign = rng.choice([1, -1])
    for i in range(n):
        temps[i] = t[i] if rng.random() > 0.05 else rng.choice(I16)
        kappas[i] = sign * k[i] if rng.random() > 0.05 else rng.choice(I16)
    lib.rm_calib_load(cal, rng.choice([0, 1, 2, 255]), temps, kappas, n)
    for _ in range(5):
        lib.rm_calib_kappa_at(cal, rng.choice([0, 1, 2]), rng.choice(I16), out)
        lib.rm_calib_temp_for(cal, rng.choice(I16 + [rng.randint(-32768, 32767)]), out)
print("ok")
"""


def test_thermal_core_at_its_extremes_under_asan_and_ubsan() -> None:
    """Extreme and random inputs to every thermal entry point, in the sanitized build:
    any signed overflow, shift UB or out-of-bounds access aborts the subprocess."""
    import subprocess
    import sys

    from robomat import _native

    result = subprocess.run([sys.executable, "-c", EXTREMES_SCRIPT], capture_output=True,
                            text=True, env=_native.sanitizer_env(), timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    assert result.stdout.strip().endswith("ok")
