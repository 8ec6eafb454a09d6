"""``robomat bench compare``: robomat's IK against what a roboticist would reach for,
Pinocchio + damped least squares and ikpy, on the same goals in the same run (issue 13).

The solvers (columns):

* ``robomat`` = ``robomat.reference.ik.solve(method="centralized")`` as it runs by default, the
  compiled kernel (``backend="c"``, :mod:`robomat.reference.fastik`);
* ``numpy`` = the same solver on its numpy float reference (``backend="numpy"``);
* ``distributed`` = the window method in Python floats, ``firmware`` = the fixed-point C
  node step (``robomat.firmware.solve_distributed``);
* ``pinocchio`` = Pinocchio's closed-loop DLS loop of its documentation
  (``examples/inverse-kinematics.py``: forward kinematics, ``log6`` error, ``Jlog6``,
  ``J^T (J J^T + damp I)^-1 e``, ``integrate``) on a model of 2n revolute joints;
* ``ikpy`` = ``ikpy.chain.Chain.inverse_kinematics`` (scipy least squares) on the same
  joints, only while a solve ends in reasonable time (``--ikpy-max-s``).

How the comparison is made fair. A beam element is a twist about its tangent followed by a
constant-curvature arc; the arc is not a revolute joint. Pinocchio and ikpy get the closest
chain of revolute joints with the same degrees of freedom and the same length: per element
a joint about the local z axis (the twist) at the element's base, then a joint about the
local y axis (the bend) half an element further, and the next element's base another half
element on (l/2, joint, l/2: the pseudo-rigid-body model of a bending segment). Straight,
both chains are n*l long with the tip at (0, 0, n*l), and a bend of theta turns the tip
frame by theta about y in both; only the lever arms differ by O(theta^2). Every solver gets
the same goals (the tip poses of :func:`.goals.random_goal`: smooth configurations with a
total bend of 1-2 rad, reachable by both chains), the same straight start, the same
tolerances (position 1e-3 of the length n*l, orientation 1e-3 rad, checked on each solver's
own tip pose), the same cap of 1000 iterations, and both position-only and 6-DOF goals.
Two differences stay, both in Pinocchio's favour: its loop has no bend limit (robomat keeps
|kappa l| <= 0.5 rad), and it takes full steps (DT = 1, ``--pin-dt``; the documentation's
DT = 0.1 needs about 70 iterations instead of 4-7, 10-25x the time).

Timing: wall time of the whole call (validation and result included) for every solver.
For each goal the solvers run in turn, interleaved, ``--repeats`` times (the order rotates
between repeats), and a goal's time is the median of its repeats: the machine is shared, so
load hits all columns alike. Solvers that take more than a second run once.

Pinocchio's ``Data`` holds second-order derivative tensors of nv x nv x nv (nv = 2n): about
64 (2n)^3 bytes, measured 0.51 GB at n = 100, 4.0 GB at n = 200, 13.4 GB at n = 300. The
benchmark skips Pinocchio where that exceeds ``--pin-max-gb`` (6) or half the free memory and
says so (n = 2000 would need 4 TB).

Pinocchio (``pin`` on PyPI) and ikpy are the optional ``bench`` extra
(``pip install -e '.[bench]'``), not runtime dependencies: when one is missing the
benchmark prints a note and leaves its column out.
"""

from __future__ import annotations

import argparse
import importlib
import math
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..reference import ik
from ..reference import kinematics as kin
from . import common, goals

NAME = "compare"
HELP = "robomat's IK against Pinocchio + DLS and ikpy, same goals, same run (issue 13)"

SIZES = [10, 20, 50, 100, 200, 500, 1000, 2000]
QUICK_SIZES = [10, 20]
MODES = ("position", "pose")
#: Column order of the table and the plot.
SOLVERS = ("pinocchio", "robomat", "numpy", "distributed", "firmware", "ikpy")
LABELS = {"pinocchio": "Pinocchio + DLS", "robomat": "robomat centralized (C)",
          "numpy": "robomat centralized (numpy reference)",
          "distributed": "robomat distributed (float)", "firmware": "robomat firmware (C, fixed)",
          "ikpy": "ikpy"}
MAX_ITERATIONS = 1000
#: Bytes of Pinocchio's Data per nv^3 (eight nv^3 tensors of doubles; measured, see above).
PIN_BYTES_PER_NV3 = 64.0
#: A solve longer than this runs once instead of --repeats times.
REPEAT_BELOW_S = 1.0


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=common.positive_int, nargs="+", default=None,
                        help=f"numbers of elements (default {' '.join(map(str, SIZES))}; "
                             f"--quick: {' '.join(map(str, QUICK_SIZES))})")
    parser.add_argument("--length", type=float, default=0.05,
                        help="element length [m] (default 0.05)")
    parser.add_argument("--repeats", type=common.positive_int, default=None,
                        help="timed repeats per goal and solver, median kept (default 3; "
                             "--quick: 1)")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                        help="goal kinds: position (position-only) and pose (6-DOF)")
    parser.add_argument("--solvers", nargs="+", choices=SOLVERS, default=list(SOLVERS),
                        help="columns to measure (default all)")
    parser.add_argument("--pin-dt", type=float, default=1.0,
                        help="Pinocchio's integration step DT (default 1; its documentation "
                             "uses 0.1)")
    parser.add_argument("--pin-damping", type=float, default=1e-12,
                        help="Pinocchio's damping 'damp' (default 1e-12, its documentation's)")
    parser.add_argument("--pin-max-gb", type=float, default=6.0,
                        help="largest Pinocchio Data to allocate [GB] (default 6: n = 200)")
    parser.add_argument("--ikpy-max-s", type=float, default=5.0,
                        help="no ikpy at larger n once its median solve took this long [s] "
                             "(default 5)")
    parser.add_argument("--budget-s", type=float, default=40.0,
                        help="a slow solver's (n, mode) cell stops after this much solving "
                             "[s], with at least one goal (default 40)")


def run(args: argparse.Namespace) -> int:
    common.check_seed_and_length(args)
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    trials = args.trials or (1 if args.quick else 5)
    repeats = args.repeats or (1 if args.quick else 3)
    data = measure(sizes, trials, repeats, args.modes, args.solvers, args.length, args.seed,
                   pin_dt=args.pin_dt, pin_damping=args.pin_damping,
                   pin_max_gb=args.pin_max_gb, ikpy_max_s=args.ikpy_max_s,
                   budget_s=args.budget_s)
    data["argv"] = ["robomat", "bench", NAME] + [a for a in _argv(args)]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    common.write_json(out / "compare.json", data)
    text = report(data)
    (out / "compare.md").write_text(text + "\n")
    plot(data, out / "compare.png")
    print(text)
    print(f"\nwritten: {out / 'compare.json'}, {out / 'compare.md'}, {out / 'compare.png'}")
    return 0


def _argv(args: argparse.Namespace) -> list[str]:
    out = []
    if args.quick:
        out.append("--quick")
    if args.sizes:
        out += ["--sizes", *map(str, args.sizes)]
    return out


# ------------------------------------------------------------------------------ solvers


class Outcome:
    """What one solve reports: success on the shared tolerances, iterations, errors."""

    def __init__(self, converged: bool, iterations: int, position_error_m: float,
                 orientation_error_rad: float, backend: str = "") -> None:
        self.backend = backend  # robomat's centralized method: "c" or "numpy"
        self.converged = converged
        self.iterations = iterations
        self.position_error_m = position_error_m
        self.orientation_error_rad = orientation_error_rad


Run = Callable[[np.ndarray, bool], Outcome]


def _import(name: str) -> tuple[Any, str]:
    try:
        return importlib.import_module(name), ""
    except Exception as exc:  # missing or broken: reported, never fatal
        return None, f"{type(exc).__name__}: {exc}"


def _robomat(method: str, n: int, length: float, **options: Any) -> Run:
    if "backend" in options and "backend" not in ik.IKOptions.__dataclass_fields__:
        # A robomat.reference.ik without the fast path runs the numpy reference, and only that.
        if options.pop("backend") != "numpy":
            raise RuntimeError("robomat.reference.ik.solve has no backend option here "
                               "(no fast path)")

    def solve(goal: np.ndarray, position_only: bool) -> Outcome:
        res = ik.solve(goal, n, length, method=method, position_only=position_only,
                       **options)
        return Outcome(res.converged, res.iterations, res.position_error_m,
                       res.orientation_error_rad, getattr(res, "backend", "numpy"))
    return solve


def _firmware(n: int, length: float) -> Run:
    solver, why = common.firmware_solver()
    if solver is None:
        raise RuntimeError(why)

    def solve(goal: np.ndarray, position_only: bool) -> Outcome:
        res = solver(goal, n, length, window=3, position_only=position_only)
        return Outcome(res.converged, res.iterations, res.position_error_m,
                       res.orientation_error_rad)
    return solve


def pinocchio_model(pin: Any, n: int, length: float) -> tuple[Any, int]:
    """(model, tip frame id): 2n revolute joints equivalent to the beam (module docstring)."""
    model = pin.Model()
    half = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5 * length]))
    parent, placement = 0, pin.SE3.Identity()
    for i in range(n):
        twist = model.addJoint(parent, pin.JointModelRZ(), placement, f"twist_{i}")
        parent = model.addJoint(twist, pin.JointModelRY(), half, f"bend_{i}")
        placement = half
    tip = model.addFrame(pin.Frame("tip", parent, half, pin.FrameType.OP_FRAME))
    return model, tip


def pinocchio_bytes(n: int) -> float:
    return PIN_BYTES_PER_NV3 * float(2 * n) ** 3


def _pinocchio(pin: Any, n: int, length: float, dt: float, damping: float) -> Run:
    model, tip = pinocchio_model(pin, n, length)
    data = model.createData()
    tol_m = 1e-3 * n * length
    tol_rad = ik.IKOptions().orientation_tolerance_rad

    def solve(goal: np.ndarray, position_only: bool) -> Outcome:
        # The loop of Pinocchio's examples/inverse-kinematics.py, with the frame of the tip
        # and robomat's stopping test (position and orientation tolerances, 1000 iterations).
        o_m_des = pin.SE3(goal[:3, :3].copy(), goal[:3, 3].copy())
        q = pin.neutral(model)
        i = 0
        while True:
            pin.framesForwardKinematics(model, data, q)
            o_m_f = data.oMf[tip]
            dp = float(np.linalg.norm(o_m_f.translation - o_m_des.translation))
            dw = float(np.linalg.norm(pin.log3(o_m_des.rotation.T @ o_m_f.rotation)))
            if dp <= tol_m and (position_only or dw <= tol_rad):
                return Outcome(True, i, dp, dw)
            if i >= MAX_ITERATIONS:
                return Outcome(False, i, dp, dw)
            if position_only:
                jac = pin.computeFrameJacobian(model, data, q, tip,
                                               pin.LOCAL_WORLD_ALIGNED)[:3]
                err = o_m_des.translation - o_m_f.translation
                v = jac.T.dot(np.linalg.solve(jac.dot(jac.T) + damping * np.eye(3), err))
            else:
                i_m_d = o_m_f.actInv(o_m_des)
                err = pin.log(i_m_d).vector
                jac = pin.computeFrameJacobian(model, data, q, tip)
                jac = -np.dot(pin.Jlog6(i_m_d.inverse()), jac)
                v = -jac.T.dot(np.linalg.solve(jac.dot(jac.T) + damping * np.eye(6), err))
            q = pin.integrate(model, q, v * dt)
            i += 1
    return solve


def ikpy_chain(n: int, length: float) -> Any:
    """The same 2n joints as an ikpy chain (origin link, joints, fixed tip link)."""
    from ikpy.chain import Chain
    from ikpy.link import OriginLink, URDFLink

    links: list[Any] = [OriginLink()]
    zero = np.zeros(3)
    for i in range(n):
        links.append(URDFLink(f"twist_{i}", np.array([0.0, 0.0, 0.0 if i == 0 else
                                                      0.5 * length]), zero,
                              rotation=np.array([0.0, 0.0, 1.0])))
        links.append(URDFLink(f"bend_{i}", np.array([0.0, 0.0, 0.5 * length]), zero,
                              rotation=np.array([0.0, 1.0, 0.0])))
    links.append(URDFLink("tip", np.array([0.0, 0.0, 0.5 * length]), zero,
                          joint_type="fixed"))
    with warnings.catch_warnings():  # ikpy warns about the origin link being inactive
        warnings.simplefilter("ignore")
        return Chain(links, active_links_mask=[False] + [True] * (2 * n) + [False])


def _ikpy(n: int, length: float) -> Run:
    chain = ikpy_chain(n, length)
    start = np.zeros(2 * n + 2)
    tol_m = 1e-3 * n * length
    tol_rad = ik.IKOptions().orientation_tolerance_rad

    def solve(goal: np.ndarray, position_only: bool) -> Outcome:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if position_only:
                q = chain.inverse_kinematics(goal[:3, 3], initial_position=start)
            else:
                q = chain.inverse_kinematics(goal[:3, 3], goal[:3, :3],
                                             orientation_mode="all", initial_position=start)
        dp, dw = kin.pose_error(chain.forward_kinematics(q), goal)
        return Outcome(dp <= tol_m and (position_only or dw <= tol_rad), -1, dp, dw)
    return solve


# ---------------------------------------------------------------------------- measuring


def _free_bytes() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return math.inf


def _solvers_at(n: int, length: float, solvers: list[str], pin: Any, ikpy_here: bool,
                pin_dt: float, pin_damping: float, pin_max_gb: float,
                ) -> tuple[dict[str, Run], list[str]]:
    """The solvers that can run at n, and a note for each that cannot (and why)."""
    notes: list[str] = []
    makers: dict[str, Callable[[], Run]] = {}
    if pin is not None:
        need = pinocchio_bytes(n)
        limit = min(pin_max_gb * 1e9, 0.5 * _free_bytes())
        if need > limit:
            notes.append(f"pinocchio n={n}: not run: its Data needs about {need / 1e9:.1f} GB "
                         f"(limit {limit / 1e9:.1f} GB: --pin-max-gb or half the free memory)")
        else:
            makers["pinocchio"] = partial(_pinocchio, pin, n, length, pin_dt, pin_damping)
    if "robomat" in solvers:
        makers["robomat"] = partial(_robomat, "centralized", n, length, backend="c")
    if "numpy" in solvers:
        makers["numpy"] = partial(_robomat, "centralized", n, length, backend="numpy")
    if "distributed" in solvers:
        makers["distributed"] = partial(_robomat, "distributed", n, length)
    if "firmware" in solvers:
        makers["firmware"] = partial(_firmware, n, length)
    if ikpy_here:
        makers["ikpy"] = partial(_ikpy, n, length)
    runs: dict[str, Run] = {}
    for name, make in makers.items():
        try:
            runs[name] = make()
        except Exception as exc:  # a solver that cannot run at this n is a note
            notes.append(f"{name} n={n}: not run: {type(exc).__name__}: {exc}")
    return runs, notes


def measure(sizes: list[int], trials: int, repeats: int, modes: list[str],
            solvers: list[str], length: float, seed: int, pin_dt: float = 1.0,
            pin_damping: float = 1e-12, pin_max_gb: float = 6.0, ikpy_max_s: float = 5.0,
            budget_s: float = 40.0) -> dict[str, Any]:
    """Every (n, mode, solver, goal): success, iterations, errors, median wall time."""
    notes: list[str] = []
    skipped: dict[str, str] = {}
    progress = common.Progress(len(sizes) * len(modes) * trials, NAME)
    pin = ikpy = None
    if "pinocchio" in solvers:
        pin, why = _import("pinocchio")
        if pin is None:
            skipped["pinocchio"] = (f"not installed ({why}); pip install -e '.[bench]' "
                                    f"(PyPI 'pin')")
    if "ikpy" in solvers:
        ikpy, why = _import("ikpy.chain")
        if ikpy is None:
            skipped["ikpy"] = f"not installed ({why}); pip install -e '.[bench]'"
    for name, why in skipped.items():
        progress.note(f"{NAME}: no {name} column: {why}")
    ikpy_stopped_at: int | None = None
    raw: list[dict[str, Any]] = []
    for n in sizes:
        ikpy_here = ikpy is not None and ikpy_stopped_at is None
        if ikpy is not None and not ikpy_here:
            notes.append(f"ikpy n={n}: not run: its median solve took more than "
                         f"{ikpy_max_s:g} s at n={ikpy_stopped_at}")
        runs, built_notes = _solvers_at(n, length, solvers, pin, ikpy_here, pin_dt,
                                        pin_damping, pin_max_gb)
        for note in built_notes:
            notes.append(note)
            progress.note(f"{NAME}: {note}")
        problems = [goals.random_goal(goals.trial_rng(seed, n, t), n, length)
                    for t in range(trials)]
        # One untimed solve each: imports, caches and the C builds stay out of the timing.
        for name, solve in list(runs.items()):
            if name in ("ikpy", "distributed") and n > 20:
                continue
            try:
                solve(problems[0].pose, True)
            except Exception as exc:
                notes.append(f"{name} n={n}: failed on the warm-up: {type(exc).__name__}: "
                             f"{exc}")
                del runs[name]
        for mode in modes:
            position_only = mode == "position"
            spent = dict.fromkeys(runs, 0.0)
            for t, problem in enumerate(problems):
                times: dict[str, list[float]] = {name: [] for name in runs}
                outcome: dict[str, Outcome] = {}
                names = list(runs)
                for rep in range(repeats if names else 0):
                    order = names[rep % len(names):] + names[:rep % len(names)]
                    for name in order:
                        if rep > 0 and times[name] and times[name][0] > REPEAT_BELOW_S:
                            continue
                        if rep == 0 and t > 0 and spent[name] >= budget_s:
                            continue
                        wall = time.perf_counter()
                        outcome[name] = runs[name](problem.pose, position_only)
                        elapsed = time.perf_counter() - wall
                        spent[name] += elapsed
                        times[name].append(elapsed)
                for name, res in outcome.items():
                    raw.append({"n": n, "mode": mode, "solver": name, "trial": t,
                                "converged": bool(res.converged),
                                "iterations": int(res.iterations),
                                "position_error_m": common.rounded(res.position_error_m),
                                "orientation_error_rad": common.rounded(
                                    res.orientation_error_rad),
                                "time_s": common.rounded(float(np.median(times[name]))),
                                **({"backend": res.backend} if res.backend else {}),
                                "repeats": len(times[name])})
                progress.step(f"n={n} {mode} trial {t}")
            for name in runs:
                if spent[name] >= budget_s and name in ("ikpy", "distributed"):
                    done = sum(1 for r in raw if r["n"] == n and r["mode"] == mode
                               and r["solver"] == name)
                    if done < trials:
                        notes.append(f"{name} n={n} {mode}: budget of {budget_s:g} s used "
                                     f"after {done} goal(s)")
        if "ikpy" in runs:
            ikpy_times = [r["time_s"] for r in raw if r["n"] == n and r["solver"] == "ikpy"]
            if ikpy_times and common.median(ikpy_times) > ikpy_max_s:
                ikpy_stopped_at = n
    return {
        "bench": NAME,
        "parameters": {"sizes": sizes, "trials": trials, "repeats": repeats, "modes": modes,
                       "solvers": solvers, "length_m": length, "seed": seed,
                       "start": "straight", "max_iterations": MAX_ITERATIONS,
                       "position_tolerance": "1e-3 of n*l", "orientation_tolerance_rad": 1e-3,
                       "pin_dt": pin_dt, "pin_damping": pin_damping, "pin_max_gb": pin_max_gb,
                       "ikpy_max_s": ikpy_max_s, "budget_s": budget_s},
        "environment": {**common.environment(), "versions": _versions()},
        "skipped": skipped,
        "notes": notes,
        "summary": summarise(raw),
        "trials": raw,
    }


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name, module in (("pinocchio", "pinocchio"), ("ikpy", "ikpy"), ("scipy", "scipy")):
        mod, _ = _import(module)
        out[name] = getattr(mod, "__version__", None) if mod is not None else None
    if out["ikpy"] is None:
        try:
            from importlib.metadata import version

            out["ikpy"] = version("ikpy")
        except Exception:
            pass
    return out


def summarise(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (n, mode, solver): success and medians over goals."""
    rows = []
    keys = sorted({(r["n"], r["mode"], r["solver"]) for r in raw},
                  key=lambda k: (k[0], MODES.index(k[1]), SOLVERS.index(k[2])))
    for n, mode, solver in keys:
        rs = [r for r in raw if (r["n"], r["mode"], r["solver"]) == (n, mode, solver)]
        rows.append({"n": n, "mode": mode, "solver": solver, "trials": len(rs),
                     "converged": sum(r["converged"] for r in rs),
                     "median_time_s": common.median(r["time_s"] for r in rs),
                     "median_iterations": common.median(r["iterations"] for r in rs
                                                        if r["iterations"] >= 0),
                     "median_position_error_m": common.median(r["position_error_m"]
                                                              for r in rs),
                     "median_orientation_error_rad": common.median(
                         r["orientation_error_rad"] for r in rs)})
    return rows


# ---------------------------------------------------------------------------- reporting


def _cell(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    its = row["median_iterations"]
    it_text = f", {its:.0f} it" if math.isfinite(its) else ""
    return (f"{common.format_time(row['median_time_s'])} "
            f"({row['converged']}/{row['trials']}{it_text})")


def report(data: dict[str, Any]) -> str:
    """Per mode a table: n, each solver's median time (successes/goals, iterations), and
    robomat's speed-up over Pinocchio."""
    summary = data["summary"]
    present = [s for s in SOLVERS if any(r["solver"] == s for r in summary)]
    lines = []
    for mode in data["parameters"]["modes"]:
        rows = []
        for n in data["parameters"]["sizes"]:
            cells = {r["solver"]: r for r in summary if r["n"] == n and r["mode"] == mode}
            if not cells:
                continue
            pin_row, fast_row = cells.get("pinocchio"), cells.get("robomat")
            speedup = (f"{pin_row['median_time_s'] / fast_row['median_time_s']:.1f}x"
                       if pin_row and fast_row and fast_row["median_time_s"] > 0 else "-")
            rows.append([n, *(_cell(cells.get(s)) for s in present), speedup])
        title = "position-only goals" if mode == "position" else "6-DOF goals (full pose)"
        lines += [f"{title}: median wall time per solve (solved/goals, median iterations)",
                  "", common.format_table(["n", *present, "Pinocchio / robomat"], rows), ""]
    lines += [f"Columns: {', '.join(f'{s} = {LABELS[s]}' for s in present)}.", ""]
    for name, why in data["skipped"].items():
        lines += [f"{name}: skipped ({why})", ""]
    for note in data["notes"]:
        lines.append(f"- {note}")
    return "\n".join(lines).rstrip()


COLORS = {"pinocchio": "tab:red", "robomat": "tab:blue", "numpy": "tab:cyan",
          "distributed": "tab:orange", "firmware": "tab:green", "ikpy": "tab:gray"}


def plot(data: dict[str, Any], path: Path) -> None:
    """Log-log median time against n, one panel per goal kind."""
    plt = common.pyplot()
    modes = data["parameters"]["modes"]
    fig, axes = plt.subplots(1, len(modes), figsize=(6.5 * len(modes), 4.8), squeeze=False)
    for ax, mode in zip(axes[0], modes, strict=True):
        for solver in SOLVERS:
            rows = [r for r in data["summary"] if r["mode"] == mode and r["solver"] == solver]
            if not rows:
                continue
            ns = [r["n"] for r in rows]
            ts = [r["median_time_s"] for r in rows]
            ax.plot(ns, ts, "-o", ms=4, color=COLORS[solver], label=LABELS[solver])
            bad = [r for r in rows if r["converged"] < r["trials"]]
            if bad:
                ax.scatter([r["n"] for r in bad], [r["median_time_s"] for r in bad], s=60,
                           marker="x", color=COLORS[solver])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("elements n (2n degrees of freedom)")
        ax.set_ylabel("median wall time per solve [s]")
        ax.set_title("position-only goals" if mode == "position" else "6-DOF goals")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("IK from a straight start to random reachable goals, same goals and "
                 "tolerances (x = not every goal solved)")
    fig.tight_layout()
    fig.savefig(path, dpi=common.DPI)
    plt.close(fig)
