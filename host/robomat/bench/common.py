"""What every bench module shares: options, progress, solvers, statistics, tables, output."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..paths import ROOT
from ..reference import ik
from ..validate import write_text
from . import goals

#: Default output folder of bench ``name``: ``bench/results/<name>/`` in the checkout.
RESULTS = ROOT / "bench" / "results"

#: What the benchmarks call a solver: ``solver(goal, n, length, kappa0=..., tau0=...,
#: **options) -> IKResult``.
Solver = Callable[..., ik.IKResult]

FIRMWARE = "firmware"


def add_common_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    """The options every bench takes (see the package docstring)."""
    parser.add_argument("--out", type=Path, default=RESULTS / name,
                        help=f"folder for the JSON and PNG results (default "
                             f"bench/results/{name}/)")
    parser.add_argument("--quick", action="store_true",
                        help="small sizes and few trials (seconds, for the tests)")
    parser.add_argument("--trials", type=positive_int, default=None,
                        help="trials per case (default depends on the bench and --quick)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")


def check_seed_and_length(args: argparse.Namespace) -> None:
    """ValueError naming the value for a negative --seed or a non-positive --length."""
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if not args.length > 0:
        raise ValueError(f"--length must be > 0 m, got {args.length}")


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


# ------------------------------------------------------------------------------ solvers


def firmware_solver() -> tuple[Solver | None, str]:
    """``robomat.firmware.solve_distributed`` if the firmware binding provides it.

    Looked up at call time, so the benches pick up the fixed-point path as soon as it lands
    (and tests can monkeypatch it). Returns ``(solver, "")`` or ``(None, why not)``.
    """
    try:
        module = importlib.import_module("robomat.firmware")
    except Exception as exc:  # a broken C build must not stop the float benches
        return None, f"robomat.firmware failed to import: {type(exc).__name__}: {exc}"
    solver = getattr(module, "solve_distributed", None)
    if not callable(solver):
        return None, "robomat.firmware.solve_distributed is not available yet"
    return solver, ""


def solver_for(method: str) -> tuple[Solver | None, str]:
    """The solver of ``method`` (``ik.METHODS`` or ``"firmware"``), or (None, reason)."""
    if method == FIRMWARE:
        return firmware_solver()
    if method not in ik.METHODS:
        raise ValueError(f"unknown method {method!r}: choose from "
                         f"{', '.join((*ik.METHODS, FIRMWARE))}")

    def solve(goal: Any, n: int, length: float, **kwargs: Any) -> ik.IKResult:
        return ik.solve(goal, n, length, method=method, **kwargs)

    return solve, ""


def load_solvers(methods: Sequence[str], window: int, length: float, planar: bool = False,
                 ) -> tuple[dict[str, Solver], dict[str, str]]:
    """Solvers of ``methods`` that are there and work: ``(solvers, {method: why skipped})``.

    Each one solves a small problem first, untimed: that keeps imports, caches and the C
    build out of the first timed trial, and a firmware path that does not build or crashes
    is skipped with its error instead of ending the benchmark.
    """
    n = max(window, 10)
    probe = goals.random_goal(goals.trial_rng(0, 0, 0), n, length, planar=planar)
    solvers: dict[str, Solver] = {}
    skipped: dict[str, str] = {}
    for method in methods:
        solver, why = solver_for(method)
        if solver is None:
            skipped[method] = why
            continue
        try:
            solve_with(method, solver, probe.pose, n, length, window, planar=planar)
        except Exception as exc:  # reported in the table and the JSON, never hidden
            skipped[method] = f"failed on a {n}-element probe: {type(exc).__name__}: {exc}"
            continue
        solvers[method] = solver
    return solvers, skipped


def solve_with(method: str, solver: Solver, goal: Any, n: int, length: float, window: int,
               **kwargs: Any) -> ik.IKResult:
    """Call ``solver`` with the window argument only for the methods that have one."""
    if method in ("distributed", "symmetric", FIRMWARE):
        return solver(goal, n, length, window=window, **kwargs)
    return solver(goal, n, length, **kwargs)


def parse_methods(text: str | Sequence[str], allowed: Sequence[str]) -> list[str]:
    """Comma- or space-separated method names, each one of ``allowed``."""
    items = text.replace(",", " ").split() if isinstance(text, str) else list(text)
    for item in items:
        if item not in allowed:
            raise ValueError(f"unknown method {item!r}: choose from {', '.join(allowed)}")
    if not items:
        raise ValueError("no method given")
    return list(dict.fromkeys(items))


def result_record(res: ik.IKResult) -> dict[str, Any]:
    """The scalar fields of an IKResult (no arrays, no history): one raw trial in the JSON."""
    return {
        "status": res.status,
        "converged": bool(res.converged),
        "iterations": int(res.iterations),
        "local_solves": int(res.local_solves),
        "position_error_m": rounded(res.position_error_m),
        "orientation_error_rad": rounded(res.orientation_error_rad),
        "elapsed_s": rounded(res.elapsed_s),
        "messages": int(res.messages),
        "bytes": int(res.bytes),
        "tail_rate": tail_rate(res.history),
    }


def tail_rate(history: Sequence[float], span: int = 10) -> float | None:
    """Mean factor by which the scaled error shrank per iteration (sweep) over the last
    ``span`` of them: near 1 means a slow linear tail, the typical way to run out of
    iterations. None for shorter histories."""
    if len(history) <= span or not history[-1 - span] > 0.0:
        return None
    return rounded((history[-1] / history[-1 - span]) ** (1.0 / span), 4)


# ---------------------------------------------------------------------------- statistics


def fit_exponent(sizes: Iterable[float], values: Iterable[float], lo: float = 100.0,
                 hi: float = 10_000.0) -> float | None:
    """Least-squares slope of log(value) against log(size) over ``lo <= size <= hi``.

    Points with a non-positive or non-finite value are left out. Returns None when fewer
    than two distinct sizes remain (no slope to fit).
    """
    pts = [(float(s), float(v)) for s, v in zip(sizes, values, strict=True)
           if lo <= float(s) <= hi and math.isfinite(float(v)) and float(v) > 0.0]
    if len({s for s, _ in pts}) < 2:
        return None
    x = np.log([s for s, _ in pts])
    y = np.log([v for _, v in pts])
    slope, _ = np.polyfit(x, y, 1)
    return float(slope)


def median(values: Iterable[float]) -> float:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(vals)) if vals else math.nan


def percentile(values: Iterable[float], q: float) -> float:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.percentile(vals, q)) if vals else math.nan


def json_safe(value: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ---------------------------------------------------------------------------- progress


class Progress:
    """A one-line counter with ETA on stderr.

    On a TTY the line is redrawn in place; otherwise (logs, CI, tests) a plain line is
    written at most every ``interval_s`` seconds and at the end, so logs stay short. The ETA
    extrapolates the elapsed time over ``work`` (default: one unit per step), so trials of
    very different cost can say so: pass ``work_total`` and each step's ``work``.
    """

    def __init__(self, total: int, label: str, stream: IO[str] | None = None,
                 interval_s: float = 10.0, work_total: float | None = None) -> None:
        self.total = max(int(total), 1)
        self.work_total = float(work_total) if work_total else float(self.total)
        self.work_done = 0.0
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s
        self.done = 0
        self.start = time.monotonic()
        self.last_print = -math.inf
        self.width = 0

    def step(self, detail: str = "", count: int = 1, work: float | None = None) -> None:
        self.done = min(self.done + count, self.total)
        self.work_done = min(self.work_done + (float(count) if work is None else work),
                             self.work_total)
        now = time.monotonic()
        final = self.done >= self.total
        if not (self.tty or final or now - self.last_print >= self.interval_s):
            return
        self.last_print = now
        elapsed = now - self.start
        eta = (elapsed / self.work_done * (self.work_total - self.work_done)
               if self.work_done > 0 else math.nan)
        line = (f"{self.label}: {self.done}/{self.total} ({100.0 * self.done / self.total:3.0f}%)"
                f"  elapsed {format_seconds(elapsed)}  eta {format_seconds(eta)}"
                f"{'  ' + detail if detail else ''}")
        if self.tty:
            pad = " " * max(0, self.width - len(line))
            self.width = len(line)
            self.stream.write("\r" + line + pad + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def note(self, text: str) -> None:
        """A message that must not be overwritten by the counter line."""
        if self.tty and self.width:
            self.stream.write("\r" + " " * self.width + "\r")
            self.width = 0
        self.stream.write(text + "\n")
        self.stream.flush()


def format_seconds(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


# ------------------------------------------------------------------------------ output


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-markdown table (readable as plain text too), columns padded."""
    cells = [[str(h) for h in headers]] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |"
             for r in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.3g}"
    return str(value)


def format_time(seconds: float) -> str:
    """Seconds in the unit that reads best (us, ms, s)."""
    if not math.isfinite(seconds):
        return "-"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.0f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.1f} ms"
    return f"{seconds:.2f} s"


def environment() -> dict[str, Any]:
    """Where a result was measured (for the JSON): machine, versions, commit, load."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "system": platform.system(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        pass
    try:
        info["commit"] = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
            text=True, timeout=5, check=False).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        info["commit"] = None
    return info


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Strict JSON; a top-level ``"trials"`` list is written one record per line (small,
    diffable files)."""
    data = json_safe(data)
    trials = data.pop("trials", None)
    text = json.dumps(data, indent=1, allow_nan=False)
    if trials is not None:
        records = ",\n  ".join(json.dumps(t, separators=(",", ":"), allow_nan=False)
                               for t in trials)
        text = text[:-2] + f',\n "trials": [\n  {records}\n ]\n}}'
    write_text(path, text + "\n")


def rounded(value: float, digits: int = 6) -> float:
    """``value`` to ``digits`` significant digits (raw trial records: keeps files small)."""
    return float(f"{value:.{digits}g}")


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


#: Figure resolution: small PNGs that can be committed.
DPI = 100
