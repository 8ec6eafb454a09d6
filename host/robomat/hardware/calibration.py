"""Calibration tables: the file format, its one validator and the lookup the firmware does.

The tables are plain data: for element i and direction ``"positive"``/``"negative"``, a
list of ``(temp_c, kappa_per_m)`` pairs with temperatures strictly increasing within
20..65 C, ``|kappa|`` non-decreasing, ``0 <= kappa <= 20`` (positive) or
``-20 <= kappa <= 0`` (negative): the rules the firmware's calibration tables check
(:func:`validate_table`). The console uploads them to a beam; the simulated procedure that
measures them (the paper's Figure 11) is :mod:`robomat.sim.calibration`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError

DIRECTIONS = ("positive", "negative")
TABLE_TEMP_MIN_C = 20.0
TABLE_TEMP_MAX_C = 65.0
TABLE_KAPPA_MAX_PER_M = 20.0
TABLE_POINTS_MIN = 2
TABLE_POINTS_MAX = 12  # RM_CALIB_MAX_POINTS (firmware/core/rm_calib.h; a test checks)
FORMAT = "robomat-calibration"
VERSION = 1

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
