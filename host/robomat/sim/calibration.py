"""The paper's Figure 11 calibration, run on the simulated beam
(:class:`robomat.sim.plant.BeamPlant`).

Procedure, for each bending direction (positive tendon, then negative):

1. straighten: heat the beam to ``straighten_c`` with no tendon load (the hot element
   forgets its shape), then cool it;
2. hang the weight (500 g, as in the paper) on that direction's tendon;
3. sweep the setpoints upward; at each one hold every element at the setpoint (a PI
   loop with feed-forward on the element's own NTC reading, power capped at 1 W) until
   the curvatures settle, then record the mean NTC temperature and the curvature as the
   overhead camera sees it (true curvature plus seeded noise);
4. switch the heaters off and let the beam cool under load (it locks), then unhang it.

``mode="all"`` heats the entire beam at once, as the paper did; ``mode="each"`` heats
one element at a time while the others stay cold (n times the simulated time).

The tables it returns are :class:`robomat.hardware.calibration.Calibration` (the file
format and its validator, which production code uses without this simulator).
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..hardware.calibration import (
    DIRECTIONS,
    TABLE_KAPPA_MAX_PER_M,
    TABLE_POINTS_MAX,
    TABLE_POINTS_MIN,
    TABLE_TEMP_MAX_C,
    TABLE_TEMP_MIN_C,
    Calibration,
    Table,
)
from ..reference.kinematics import FloatArray
from .plant import BeamPlant, temperature_from_adc, weight_tension_n

#: Default sweep: dense where PCL softens (curvature changes fastest between 44 and 56 C).
DEFAULT_SETPOINTS_C = (25.0, 34.0, 40.0, 44.0, 47.0, 50.0, 53.0, 56.0, 58.0, 60.0)

@dataclass(frozen=True)
class CalibrationOptions:
    """Knobs of :func:`calibrate` (defaults: the paper's 500 g, a 1 s step)."""

    load_kg: float = 0.5
    setpoints_c: tuple[float, ...] = DEFAULT_SETPOINTS_C
    dt_s: float = 1.0
    min_hold_s: float = 60.0
    max_hold_s: float = 900.0
    settle_window_s: float = 20.0
    settle_per_m_per_s: float = 2e-4   # curvature rate below which an element has settled
    record_window_s: float = 10.0
    straighten_c: float = 62.0
    straighten_s: float = 300.0
    cool_to_c: float = 26.0
    max_cool_s: float = 3600.0
    vision_noise_per_m: float = 0.02
    power_limit_w: float = 1.0
    kp_per_k: float = 0.15             # duty fraction per kelvin of error
    ki_per_k_s: float = 0.002

    def __post_init__(self) -> None:
        sp = self.setpoints_c
        if not TABLE_POINTS_MIN <= len(sp) <= TABLE_POINTS_MAX:
            raise InputError(f"{len(sp)} setpoints: need {TABLE_POINTS_MIN}..{TABLE_POINTS_MAX}")
        if any(b - a < 1.0 for a, b in zip(sp, sp[1:], strict=False)):
            raise InputError(f"setpoints {sp} must increase by >= 1 K each")
        if sp[0] < TABLE_TEMP_MIN_C + 1.0 or sp[-1] > TABLE_TEMP_MAX_C - 1.0:
            raise InputError(f"setpoints {sp} must lie within {TABLE_TEMP_MIN_C + 1}.."
                             f"{TABLE_TEMP_MAX_C - 1} C")
        for name in ("dt_s", "min_hold_s", "max_hold_s", "settle_window_s", "record_window_s",
                     "power_limit_w"):
            if not getattr(self, name) > 0.0:
                raise InputError(f"CalibrationOptions.{name} must be > 0, got "
                                 f"{getattr(self, name)}")
        if not self.load_kg > 0.0:
            raise InputError(f"load_kg must be > 0 kg, got {self.load_kg}")


class _Heater:
    """Host-side PI with feed-forward on each element's NTC reading (the test bench's
    controller: it only needs to hold temperatures, not to be the firmware's PID)."""

    def __init__(self, plant: BeamPlant, opts: CalibrationOptions) -> None:
        self.plant = plant
        self.opts = opts
        p = plant.params
        self.duty_max = min(1.0, opts.power_limit_w / p.full_power_w)
        # Feed-forward from the nominal loss to ambient: the bench knows roughly what
        # holding a temperature costs.
        self.ff_per_k = p.ambient_conductance_w_per_k / p.full_power_w
        self.integral = np.zeros(plant.n)

    def step(self, target_c: FloatArray, active: FloatArray,
             tension_pos_n: float, tension_neg_n: float) -> FloatArray:
        """One control period; returns the measured temperatures before the step."""
        plant, opts = self.plant, self.opts
        measured = temperature_from_adc(plant.adc_counts())
        err = target_c - measured
        base = self.ff_per_k * (target_c - plant.params.ambient_c) + opts.kp_per_k * err
        trial = self.integral + err * opts.dt_s
        duty = base + opts.ki_per_k_s * trial
        # Conditional integration (anti-windup): the long full-power ramp between setpoints
        # must not wind the integral up, or the element overshoots, and a PCL element
        # keeps the curvature of its hottest moment (crystallisation lag).
        unsaturated = (duty > 0.0) & (duty < self.duty_max)
        self.integral = np.where(unsaturated, trial, self.integral)
        duty = np.where(active, np.clip(base + opts.ki_per_k_s * self.integral, 0.0,
                                        self.duty_max), 0.0)
        plant.step(opts.dt_s, duty, tension_pos_n, tension_neg_n)
        return measured


def _straighten(plant: BeamPlant, heater: _Heater, active: FloatArray) -> None:
    """Heat the active elements unloaded (they forget their shape), then cool them."""
    opts = heater.opts
    target = np.full(plant.n, opts.straighten_c)
    heater.integral[:] = 0.0
    elapsed = 0.0
    hot_for = 0.0
    while hot_for < opts.straighten_s and elapsed < opts.straighten_s + opts.max_cool_s:
        measured = heater.step(target, active, 0.0, 0.0)
        elapsed += opts.dt_s
        if np.all(measured[active] > opts.straighten_c - 1.5):
            hot_for += opts.dt_s
    _cool(plant, heater, 0.0, 0.0)


def _cool(plant: BeamPlant, heater: _Heater, tension_pos_n: float, tension_neg_n: float) -> None:
    opts = heater.opts
    off = np.zeros(plant.n)
    elapsed = 0.0
    while elapsed < opts.max_cool_s and plant.temperatures_c.max() > opts.cool_to_c:
        plant.step(opts.dt_s, off, tension_pos_n, tension_neg_n)
        elapsed += opts.dt_s


def _sweep(plant: BeamPlant, heater: _Heater, active: FloatArray, direction: str,
           rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Hold each setpoint until the active elements settle; (temps, kappas) of shape
    (points, n)."""
    opts = heater.opts
    tension = weight_tension_n(opts.load_kg)
    f_pos, f_neg = (tension, 0.0) if direction == "positive" else (0.0, tension)
    window = max(1, round(opts.settle_window_s / opts.dt_s))
    record = max(1, round(opts.record_window_s / opts.dt_s))
    temps, kappas = [], []
    for setpoint in opts.setpoints_c:
        target = np.full(plant.n, setpoint)
        history: list[FloatArray] = []
        readings: list[FloatArray] = []
        elapsed = 0.0
        while True:
            readings.append(heater.step(target, active, f_pos, f_neg))
            history.append(plant.kappa_per_m)
            elapsed += opts.dt_s
            if elapsed >= opts.max_hold_s:
                break
            if elapsed >= opts.min_hold_s and len(history) > window:
                rate = np.abs(history[-1] - history[-1 - window]) / (window * opts.dt_s)
                near = np.abs(readings[-1] - setpoint) < 1.0
                if np.all(rate[active] < opts.settle_per_m_per_s) and np.all(near[active]):
                    break
        temps.append(np.mean(readings[-record:], axis=0))
        seen = plant.kappa_per_m + rng.normal(0.0, opts.vision_noise_per_m, plant.n)
        kappas.append(seen)
    _cool(plant, heater, f_pos, f_neg)
    return np.array(temps), np.array(kappas)


def _as_table(temps_c: FloatArray, kappas: FloatArray, direction: str) -> Table:
    """Make one element's measurements a valid firmware table: clamp to the ranges, make
    |kappa| non-decreasing (a cumulative maximum: the measurement noise is far below the
    steps) and temperatures strictly increasing."""
    sign = 1.0 if direction == "positive" else -1.0
    mags = np.clip(sign * kappas, 0.0, TABLE_KAPPA_MAX_PER_M)
    mags = np.maximum.accumulate(mags)
    t = np.clip(temps_c, TABLE_TEMP_MIN_C, TABLE_TEMP_MAX_C)
    out: Table = []
    prev = -math.inf
    for temp, mag in zip(t, mags, strict=True):
        temp = max(float(temp), prev + 0.01)
        out.append((round(temp, 3), round(float(sign * mag), 4) + 0.0))
        prev = round(temp, 3)
    return out


def calibrate(plant: BeamPlant, options: CalibrationOptions | None = None, *,
              mode: str = "all", seed: int | None = None) -> Calibration:
    """Run the Figure 11 procedure on ``plant`` (its state is changed: it ends cold,
    unloaded, with the shape the last sweep left) and return the tables.

    ``mode``: ``"all"`` heats the whole beam at once (the paper); ``"each"`` one element at
    a time. ``seed`` seeds the camera noise (default: the plant's seed).
    """
    opts = options if options is not None else CalibrationOptions()
    if mode not in ("all", "each"):
        raise InputError(f"mode {mode!r} must be 'all' or 'each'")
    rng = np.random.default_rng(plant.seed if seed is None else seed)
    heater = _Heater(plant, opts)
    start_s = plant.time_s
    start_j = plant.energy_j
    n = plant.n
    groups = [np.ones(n, dtype=bool)] if mode == "all" else [np.arange(n) == i for i in range(n)]
    tables: dict[str, list[Table]] = {}
    for direction in DIRECTIONS:
        temps = np.zeros((len(opts.setpoints_c), n))
        kappas = np.zeros((len(opts.setpoints_c), n))
        for active in groups:
            _straighten(plant, heater, active)
            t, k = _sweep(plant, heater, active, direction, rng)
            temps[:, active] = t[:, active]
            kappas[:, active] = k[:, active]
        tables[direction] = [_as_table(temps[:, i], kappas[:, i], direction) for i in range(n)]
    plant.hang_weights()
    metadata = {
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "source": "simulated plant (robomat.sim.plant.BeamPlant)",
        "plant_seed": plant.seed,
        "noise_seed": plant.seed if seed is None else seed,
        "n_elements": n,
        "element_length_m": plant.element_length_m,
        "mode": mode,
        "load_kg": opts.load_kg,
        "load_n": weight_tension_n(opts.load_kg),
        "setpoints_c": list(opts.setpoints_c),
        "power_limit_w": opts.power_limit_w,
        "sim_time_s": plant.time_s - start_s,
        "energy_j": plant.energy_j - start_j,
    }
    return Calibration(tables["positive"], tables["negative"], metadata)
