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

The tables are plain data: for element i and direction ``"positive"``/``"negative"``, a
list of ``(temp_c, kappa_per_m)`` pairs with temperatures strictly increasing within
20..65 C, ``|kappa|`` non-decreasing, ``0 <= kappa <= 20`` (positive) or
``-20 <= kappa <= 0`` (negative): the rules the firmware's calibration tables check
(:func:`validate_table`).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..reference.kinematics import FloatArray
from ..sim.plant import BeamPlant, temperature_from_adc, weight_tension_n

DIRECTIONS = ("positive", "negative")
TABLE_TEMP_MIN_C = 20.0
TABLE_TEMP_MAX_C = 65.0
TABLE_KAPPA_MAX_PER_M = 20.0
TABLE_POINTS_MIN = 2
TABLE_POINTS_MAX = 12  # RM_CALIB_MAX_POINTS (firmware/core/rm_calib.h; a test checks)
FORMAT = "robomat-calibration"
VERSION = 1

#: Default sweep: dense where PCL softens (curvature changes fastest between 44 and 56 C).
DEFAULT_SETPOINTS_C = (25.0, 34.0, 40.0, 44.0, 47.0, 50.0, 53.0, 56.0, 58.0, 60.0)

#: A file describes at most this many elements (the CLI's largest simulated beam).
MAX_ELEMENTS = 1000
#: ... which is under 1 MB of JSON as :meth:`Calibration.save` writes it; more is not one.
MAX_FILE_BYTES = 4 << 20

Table = list[tuple[float, float]]


def _finite_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond any float
        return False


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


def _refuse_constant(name: str) -> float:
    raise InputError(f"{name} is not a number a table may hold (not valid JSON either)")


def validate_table(points: Sequence[tuple[float, float]], direction: str) -> None:
    """Raise :class:`InputError` unless ``points`` is a valid table for ``direction``."""
    if direction not in DIRECTIONS:
        raise InputError(f"direction {direction!r} must be one of {DIRECTIONS}")
    if not TABLE_POINTS_MIN <= len(points) <= TABLE_POINTS_MAX:
        raise InputError(f"a table needs {TABLE_POINTS_MIN}..{TABLE_POINTS_MAX} points, got "
                         f"{len(points)}")
    sign = 1.0 if direction == "positive" else -1.0
    prev_t, prev_k = -math.inf, 0.0
    for idx, (temp_c, kappa) in enumerate(points):
        if not (math.isfinite(temp_c) and TABLE_TEMP_MIN_C <= temp_c <= TABLE_TEMP_MAX_C):
            raise InputError(f"point {idx}: temperature {temp_c} C outside "
                             f"{TABLE_TEMP_MIN_C}..{TABLE_TEMP_MAX_C} C")
        if not temp_c > prev_t:
            raise InputError(f"point {idx}: temperature {temp_c} C not above the previous "
                             f"{prev_t} C (must increase strictly)")
        if not (math.isfinite(kappa) and 0.0 <= sign * kappa <= TABLE_KAPPA_MAX_PER_M):
            raise InputError(f"point {idx}: curvature {kappa} 1/m outside the {direction} "
                             f"range (|kappa| <= {TABLE_KAPPA_MAX_PER_M} 1/m, sign {sign:+.0f})")
        if sign * kappa < prev_k:
            raise InputError(f"point {idx}: |curvature| {abs(kappa)} 1/m below the previous "
                             f"{prev_k} 1/m (must not decrease)")
        prev_t, prev_k = temp_c, sign * kappa


def _interp_setpoint(points: Table, kappa_per_m: float) -> float:
    temps = np.array([p[0] for p in points])
    mags = np.abs(np.array([p[1] for p in points]))
    target = abs(kappa_per_m)
    if target <= mags[0]:
        return float(temps[0])
    if target >= mags[-1]:
        return float(temps[-1])
    # The first point reaching the target: a flat stretch resolves to its cold end, as
    # rm_calib_temp_for does.
    hi = int(np.searchsorted(mags, target, side="left"))
    lo = hi - 1
    frac = (target - mags[lo]) / (mags[hi] - mags[lo])
    return float(temps[lo] + frac * (temps[hi] - temps[lo]))


@dataclass
class Calibration:
    """Per-element curvature-vs-temperature tables for both bending directions."""

    positive: list[Table]
    negative: list[Table]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.positive) != len(self.negative):
            raise InputError(f"{len(self.positive)} positive tables but {len(self.negative)} "
                             "negative ones")
        for direction in DIRECTIONS:
            for i, points in enumerate(self.tables(direction)):
                try:
                    validate_table(points, direction)
                except InputError as exc:
                    raise InputError(f"element {i} {direction} table: {exc}") from None

    @property
    def n(self) -> int:
        return len(self.positive)

    def tables(self, direction: str) -> list[Table]:
        if direction == "positive":
            return self.positive
        if direction == "negative":
            return self.negative
        raise InputError(f"direction {direction!r} must be one of {DIRECTIONS}")

    def table(self, element: int, direction: str) -> Table:
        """The ``(temp_c, kappa_per_m)`` pairs of one element and direction."""
        if not 0 <= element < self.n:
            raise InputError(f"element {element} outside 0..{self.n - 1}")
        return list(self.tables(direction)[element])

    def setpoint_c(self, element: int, kappa_per_m: float) -> float:
        """Float reference of the firmware's lookup: the temperature [C] at which the
        element reaches ``kappa_per_m`` under the calibration load (linear interpolation
        in |kappa|, clamped to the table's ends; the sign picks the direction)."""
        direction = "positive" if kappa_per_m >= 0.0 else "negative"
        return _interp_setpoint(self.table(element, direction), kappa_per_m)

    # -- files ----------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        elements = []
        for i in range(self.n):
            entry: dict[str, Any] = {"index": i}
            for direction in DIRECTIONS:
                pts = self.tables(direction)[i]
                entry[direction] = {"temp_c": [p[0] for p in pts],
                                    "kappa_per_m": [p[1] for p in pts]}
            elements.append(entry)
        return {"format": FORMAT, "version": VERSION, "metadata": self.metadata,
                "elements": elements}

    @classmethod
    def from_json(cls, data: Any, source: str = "calibration") -> Calibration:
        """The one validator of calibration files (``sim --calibration``, the console's
        ``calib upload``, :func:`load`): InputError naming ``source``, the field (as
        ``elements[2].positive.temp_c[1]``), the value and what it must be."""
        def bad(field_name: str, must: str, value: Any) -> InputError:
            shown = json.dumps(value) if _jsonable(value) else repr(value)
            if len(shown) > 60:
                shown = shown[:57] + "..."
            return InputError(f"{source}: {field_name} must be {must}, got {shown} (not a "
                              f"{FORMAT} file as `robomat calibrate --out` writes them)")

        if not isinstance(data, dict):
            raise bad("the top level", "a JSON object", type(data).__name__)
        if data.get("format") != FORMAT or data.get("version") != VERSION:
            raise InputError(f"{source}: not a {FORMAT} version {VERSION} file (format "
                             f"{data.get('format')!r}, version {data.get('version')!r})")
        elements = data.get("elements")
        if not isinstance(elements, list) or not elements:
            raise bad("elements", "a non-empty list", elements)
        if len(elements) > MAX_ELEMENTS:
            raise bad("elements", f"a list of at most {MAX_ELEMENTS} entries",
                      f"{len(elements)} entries")
        metadata = data.get("metadata", {})
        if not isinstance(metadata, dict):
            raise bad("metadata", "an object", metadata)
        tables: dict[str, list[Table]] = {d: [] for d in DIRECTIONS}
        for i, entry in enumerate(elements):
            where = f"elements[{i}]"
            if not isinstance(entry, dict):
                raise bad(where, "an object", entry)
            if entry.get("index") != i or isinstance(entry.get("index"), bool):
                raise bad(f"{where}.index", f"{i}", entry.get("index"))
            for direction in DIRECTIONS:
                table = entry.get(direction)
                if not isinstance(table, dict):
                    raise bad(f"{where}.{direction}", "an object with temp_c and kappa_per_m",
                              table)
                columns = []
                for key in ("temp_c", "kappa_per_m"):
                    values = table.get(key)
                    if not isinstance(values, list) or not (
                            TABLE_POINTS_MIN <= len(values) <= TABLE_POINTS_MAX):
                        raise bad(f"{where}.{direction}.{key}",
                                  f"a list of {TABLE_POINTS_MIN}..{TABLE_POINTS_MAX} numbers",
                                  values if not isinstance(values, list)
                                  else f"{len(values)} numbers")
                    for j, value in enumerate(values):
                        if not _finite_number(value):
                            raise bad(f"{where}.{direction}.{key}[{j}]", "a finite number",
                                      value)
                    columns.append([float(x) for x in values])
                temps, kappas = columns
                if len(temps) != len(kappas):
                    raise InputError(f"{source}: {where}.{direction}: {len(temps)} "
                                     f"temperatures but {len(kappas)} curvatures (one each)")
                tables[direction].append(list(zip(temps, kappas, strict=True)))
        try:
            return cls(tables["positive"], tables["negative"], dict(metadata))
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None

    def save(self, path: str | Path) -> Path:
        """Write the tables and metadata as JSON (atomically: a failure leaves no half
        file); returns the path."""
        from ..validate import write_text

        return write_text(path, json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a file written by :meth:`save`, validating it all (:meth:`from_json`)."""
        source = str(path)
        file = Path(path)
        if file.is_dir():
            raise InputError(f"{source} is a directory, not a {FORMAT} file")
        try:
            size = file.stat().st_size
            if size > MAX_FILE_BYTES:
                raise InputError(f"{source}: {size} bytes, more than a {FORMAT} file of "
                                 f"{MAX_ELEMENTS} elements can be ({MAX_FILE_BYTES} B)")
            text = file.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputError(f"{source}: No such file") from None
        except UnicodeDecodeError:
            raise InputError(f"{source}: not valid JSON (not UTF-8 text)") from None
        except OSError as exc:
            raise InputError(f"{source}: cannot read it: {exc.strerror or exc}") from None
        try:
            data = json.loads(text, parse_constant=_refuse_constant)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise InputError(f"{source}: not valid JSON ({exc})") from None
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
        return cls.from_json(data, source)

    def plot(self, path: str | Path) -> Path:
        """Figure 11 style: curvature vs temperature per element, one panel per direction."""
        from ..reference.plotting import pyplot

        plt = pyplot()
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=False)
        cmap = plt.get_cmap("viridis")
        for ax, direction in zip(axes, DIRECTIONS, strict=True):
            for i, pts in enumerate(self.tables(direction)):
                t = [p[0] for p in pts]
                k = [p[1] for p in pts]
                ax.plot(t, k, "o-", ms=3, lw=1, color=cmap(i / max(1, self.n - 1)),
                        label=f"element {i}" if self.n <= 12 else None)
            ax.set_title(f"{direction} curvature")
            ax.set_xlabel("temperature [C]")
            ax.set_ylabel("curvature [1/m]")
            ax.grid(True, alpha=0.3)
            if self.n <= 12:
                ax.legend(fontsize=7)
        load_kg = self.metadata.get("load_kg")
        fig.suptitle("curvature vs temperature under constant load"
                     + (f" ({load_kg * 1000:.0f} g)" if load_kg is not None else ""))
        fig.tight_layout()
        from ..validate import savefig

        try:
            return savefig(fig, path, dpi=110)
        finally:
            plt.close(fig)


def load(path: str | Path) -> Calibration:
    """Module-level alias of :meth:`Calibration.load`."""
    return Calibration.load(path)


# -- the procedure ---------------------------------------------------------------------------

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


def tables_from_arrays(temps_c: ArrayLike, kappa_pos: ArrayLike,
                       kappa_neg: ArrayLike) -> Calibration:
    """Build a Calibration from (points, n) arrays (tests, hand-made tables)."""
    t = np.asarray(temps_c, dtype=float)
    kp = np.asarray(kappa_pos, dtype=float)
    kn = np.asarray(kappa_neg, dtype=float)
    if t.shape != kp.shape or t.shape != kn.shape or t.ndim != 2:
        raise InputError(f"temps, positive and negative curvatures must be (points, n) "
                         f"arrays of one shape, got {t.shape}, {kp.shape}, {kn.shape}")
    pos = [[(float(a), float(b)) for a, b in zip(t[:, i], kp[:, i], strict=True)]
           for i in range(t.shape[1])]
    neg = [[(float(a), float(b)) for a, b in zip(t[:, i], kn[:, i], strict=True)]
           for i in range(t.shape[1])]
    return Calibration(pos, neg, {"source": "arrays"})
