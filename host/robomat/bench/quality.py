"""``robomat bench quality``: how often and how well each method reaches the paper's
configurations a-j from random initial conditions (the paper's Figures 9 and 10).

For every configuration (its tip pose is the goal; n = 10 elements of 0.05 m by default),
``trials`` random initial conditions (:func:`.goals.random_start`: theta_i uniform within
the bend limit, tau_i uniform in [-pi, pi), i.e. any bending plane; the same starts for
every method) are solved by each method with the default tolerances of :mod:`robomat.reference.ik`
(0.1 % of the beam length, 1 mrad). Reported per (configuration, method): success rate,
median and 95th-percentile final position and orientation errors, median iterations
(sweeps), the status counts. The solutions for configuration g are drawn in Cartesian
space (Figure 10).

Next to the random starts, the straight start a user gets by default (issue 14): every
configuration from kappa = tau = 0 at n = 3, 5, 10, 30, 100, 300 and 1,000 (``--straight``),
by every method, with the iterations (centralized) or sweeps (distributed, firmware)
needed and the stall escapes taken (``robomat.reference.ik.MAX_ESCAPES``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ..reference import configurations, ik
from ..reference import kinematics as kin
from ..validate import savefig
from . import common, goals

NAME = "quality"
HELP = "success and final errors on configurations a-j from random starts (Figures 9, 10)"

METHODS = ("centralized", "distributed", "symmetric", common.FIRMWARE)
TRIALS = 100
QUICK_TRIALS = 5
QUICK_CONFIGS = ("a", "f", "g")
NODES = 10
LENGTH_M = 0.05
#: The configuration whose solutions are drawn in Cartesian space (the paper's Figure 10).
SCATTER_CONFIG = "g"
#: Configurations that both methods must solve at least this often (issue 2).
SMOOTH_CONFIGS = ("a", "b", "c", "d", "e", "f")
TARGET_SUCCESS = 0.95
#: Beam sizes of the straight-start column (issue 14); --quick runs the small ones.
STRAIGHT_NODES = (3, 5, 10, 30, 100, 300, 1000)
QUICK_STRAIGHT_NODES = (3, 10)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--nodes", type=common.positive_int, default=NODES,
                        help=f"elements n (default {NODES})")
    parser.add_argument("--length", type=float, default=LENGTH_M,
                        help=f"element arc length [m] (default {LENGTH_M})")
    parser.add_argument("--configs", nargs="+", default=None,
                        help="configurations (default a..j; --quick: "
                             f"{' '.join(QUICK_CONFIGS)})")
    parser.add_argument("--methods", nargs="+", default=list(METHODS),
                        help=f"methods (default: {' '.join(METHODS)}; 'firmware' is skipped "
                             "with a note until robomat.firmware.solve_distributed exists)")
    parser.add_argument("--window", type=common.positive_int, default=3,
                        help="distributed window m (default 3)")
    parser.add_argument("--straight", type=common.positive_int, nargs="*", default=None,
                        help="n of the straight-start column (default "
                             f"{' '.join(map(str, STRAIGHT_NODES))}; --quick: "
                             f"{' '.join(map(str, QUICK_STRAIGHT_NODES))}; none: skip it)")
    parser.add_argument("--twist-range", type=float, default=math.pi,
                        help="initial twists are uniform in [-R, R) rad (default pi: any "
                             "bending plane)")


def run(args: argparse.Namespace) -> int:
    all_configs = configurations.load()
    names = args.configs or (list(QUICK_CONFIGS) if args.quick else sorted(all_configs))
    for name in names:
        configurations.get(name)  # ValueError naming the choices
    trials = args.trials or (QUICK_TRIALS if args.quick else TRIALS)
    methods = common.parse_methods(args.methods, METHODS)
    common.check_seed_and_length(args)
    if args.window > args.nodes:
        raise ValueError(f"--window {args.window} is larger than --nodes {args.nodes}")
    if not 0.0 <= args.twist_range <= math.pi:
        raise ValueError(f"--twist-range must be in [0, pi] rad, got {args.twist_range}")
    data = measure(names, methods, trials, args.seed, args.nodes, args.length, args.window,
                   args.twist_range)
    straight_nodes = (args.straight if args.straight is not None
                      else list(QUICK_STRAIGHT_NODES if args.quick else STRAIGHT_NODES))
    data["straight"] = measure_straight(names, methods, straight_nodes, args.length,
                                        args.window)
    data["argv"] = sys.argv[1:]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    common.write_json(out / "quality.json", data)
    plot_success(data, out / "quality.png")
    written = [out / "quality.json", out / "quality.png"]
    if any(r["config"] == SCATTER_CONFIG for r in data["trials"]):
        plot_scatter(data, out / f"quality_{SCATTER_CONFIG}.png")
        written.append(out / f"quality_{SCATTER_CONFIG}.png")
    print(report(data))
    print(f"\nwrote {', '.join(map(str, written))}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- measuring


def measure(names: list[str], methods: list[str], trials: int, seed: int, n: int,
            length: float, window: int, twist_range: float) -> dict[str, Any]:
    """Run the trials; returns the JSON document (raw trials and summary)."""
    solvers, skipped = common.load_solvers(methods, window, length)
    progress = common.Progress(len(names) * len(solvers) * trials, NAME)
    for method, why in skipped.items():
        progress.note(f"{NAME}: skipping {method}: {why}")
    theta_max = configurations.get(names[0]).theta_max if names else 0.5
    raw: list[dict[str, Any]] = []
    goal_tips: dict[str, list[float]] = {}
    shapes: dict[str, Any] = {}
    for name in names:
        cfg = configurations.get(name)
        goal = cfg.goal(n, length)
        goal_tips[name] = goal[:3, 3].tolist()
        if name == SCATTER_CONFIG:
            k, t = cfg.profile(n, length)
            shapes["goal"] = {"kappa": k.tolist(), "tau": t.tolist()}
        cfg_index = ord(name) - ord("a")
        for trial in range(trials):
            kappa0, tau0 = goals.random_start(goals.trial_rng(seed, cfg_index, trial), n,
                                              length, cfg.theta_max, twist_range)
            for method, solver in solvers.items():
                kwargs: dict[str, Any] = {"kappa0": kappa0, "tau0": tau0}
                if cfg.theta_max != ik.IKOptions.theta_max:
                    kwargs["theta_max"] = cfg.theta_max
                res = common.solve_with(method, solver, goal, n, length, window, **kwargs)
                tip = kin.tip_pose(res.kappa, res.tau, length)
                rec = {"config": name, "method": method, "trial": trial,
                       **common.result_record(res),
                       "tip_m": [round(float(v), 6) for v in tip[:3, 3]]}
                if name == SCATTER_CONFIG:
                    rec["kappa"] = [round(float(v), 5) for v in res.kappa]
                    rec["tau"] = [round(float(v), 5) for v in res.tau]
                rec = compact(rec)
                raw.append(rec)
                progress.step(f"{name} {method} {res.status}")
    return {
        "bench": NAME,
        "parameters": {"configs": names, "methods": methods, "trials": trials, "seed": seed,
                       "nodes": n, "length_m": length, "window": window,
                       "theta_max_rad": theta_max, "twist_range_rad": twist_range,
                       "position_tolerance_m": 1e-3 * n * length,
                       "orientation_tolerance_rad": ik.IKOptions.orientation_tolerance_rad,
                       "start": "theta uniform in [-theta_max, theta_max], tau uniform in "
                                "[-twist_range, twist_range)"},
        "environment": common.environment(),
        "skipped": skipped,
        "goal_tips_m": goal_tips,
        "goal_shape": shapes.get("goal"),
        "summary": summarise(raw),
        "trials": raw,
    }


def measure_straight(names: list[str], methods: list[str], sizes: list[int], length: float,
                     window: int) -> dict[str, Any]:
    """Every configuration from the straight start (the default) at every n of ``sizes``:
    one solve per (configuration, n, method); the records as the random starts' plus the
    stall escapes taken."""
    solvers, skipped = common.load_solvers(methods, window, length)
    sizes = [n for n in sizes if n >= window]
    progress = common.Progress(len(names) * len(solvers) * len(sizes), f"{NAME} straight")
    raw: list[dict[str, Any]] = []
    for n in sizes:
        for name in names:
            cfg = configurations.get(name)
            goal = cfg.goal(n, length)
            kwargs: dict[str, Any] = {}
            if cfg.theta_max != ik.IKOptions.theta_max:
                kwargs["theta_max"] = cfg.theta_max
            for method, solver in solvers.items():
                res = common.solve_with(method, solver, goal, n, length, window, **kwargs)
                rec = {"config": name, "method": method, "nodes": n,
                       **common.result_record(res), "escapes": int(res.escapes)}
                raw.append(compact(rec))
                progress.step(f"{name} n={n} {method} {res.status}")
    return {"nodes": sizes, "skipped": skipped, "trials": raw}


def compact(rec: dict[str, Any]) -> dict[str, Any]:
    """A raw record as written (3,000 of them): 4 significant digits for errors and times,
    and no message counts (at n = 10 they follow from the sweeps; the scaling bench has them).
    """
    out = {k: v for k, v in rec.items() if k not in ("messages", "bytes")}
    for key in ("position_error_m", "orientation_error_rad", "elapsed_s"):
        out[key] = common.rounded(out[key], 4)
    return out


def summarise(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    keys = list(dict.fromkeys((r["config"], r["method"]) for r in raw))
    for name, method in sorted(keys, key=lambda k: (k[0], METHODS.index(k[1]))):
        rs = [r for r in raw if r["config"] == name and r["method"] == method]
        ok = [r for r in rs if r["converged"]]
        bad = [r for r in rs if not r["converged"]]
        pos = [r["position_error_m"] for r in rs]
        ori = [r["orientation_error_rad"] for r in rs]
        rows.append({
            "config": name, "method": method, "trials": len(rs), "converged": len(ok),
            "success_rate": len(ok) / len(rs),
            "statuses": dict(Counter(r["status"] for r in rs)),
            "median_position_error_m": common.median(pos),
            "p95_position_error_m": common.percentile(pos, 95),
            "median_orientation_error_rad": common.median(ori),
            "p95_orientation_error_rad": common.percentile(ori, 95),
            "median_iterations": common.median(r["iterations"] for r in rs),
            "median_iterations_converged": common.median(r["iterations"] for r in ok),
            "median_time_s": common.median(r["elapsed_s"] for r in rs),
            "failed_median_position_error_m": common.median(r["position_error_m"] for r in bad),
            "failed_median_orientation_error_rad": common.median(
                r["orientation_error_rad"] for r in bad),
            "failed_median_tail_rate": common.median(
                r["tail_rate"] for r in bad if r.get("tail_rate")),
        })
    return rows


def totals(summary: list[dict[str, Any]], configs: tuple[str, ...] | None = None,
           ) -> dict[str, float]:
    """Success rate per method over all trials of ``configs`` (default: all)."""
    out: dict[str, float] = {}
    for method in dict.fromkeys(r["method"] for r in summary):
        rows = [r for r in summary if r["method"] == method
                and (configs is None or r["config"] in configs)]
        if rows:
            out[method] = sum(r["converged"] for r in rows) / sum(r["trials"] for r in rows)
    return out


# ---------------------------------------------------------------------------- reporting


def report(data: dict[str, Any]) -> str:
    headers = ["config", "method", "success", "median pos err [m]", "p95 pos err [m]",
               "median ori err [rad]", "p95 ori err [rad]", "median iters", "median time",
               "statuses"]
    rows = [[r["config"], r["method"], f"{100.0 * r['success_rate']:.0f}%",
             f"{r['median_position_error_m']:.1e}", f"{r['p95_position_error_m']:.1e}",
             f"{r['median_orientation_error_rad']:.1e}", f"{r['p95_orientation_error_rad']:.1e}",
             f"{r['median_iterations']:.0f}", common.format_time(r["median_time_s"]),
             " ".join(f"{k}:{v}" for k, v in sorted(r["statuses"].items()))]
            for r in data["summary"]]
    p = data["parameters"]
    lines = [f"n = {p['nodes']} elements of {p['length_m']} m, {p['trials']} random starts "
             f"per configuration", "", common.format_table(headers, rows), ""]
    for method, why in data["skipped"].items():
        lines.append(f"{method}: skipped ({why})")
    if data["skipped"]:
        lines.append("")
    straight = data.get("straight")
    if straight and straight["trials"]:
        lines += [straight_report(straight), ""]
    lines += ["Targets (issue 2) and the straight start (issue 14):", ""]
    lines += [f"- {t['target']}: {t['measured']} -> {t['verdict']}" for t in targets(data)]
    return "\n".join(lines)


def straight_cell(rec: dict[str, Any]) -> str:
    """'13*' = converged in 13 iterations or sweeps, one star per stall escape; a failure
    names its status."""
    if rec["converged"]:
        return f"{rec['iterations']}" + "*" * rec.get("escapes", 0)
    return f"{rec['status']} ({rec['iterations']})"


def straight_report(straight: dict[str, Any]) -> str:
    """One row per configuration, one column per n; each cell the iterations (centralized)
    or sweeps (distributed, firmware) to converge from the straight start, the methods in
    METHODS order separated by slashes."""
    raw = straight["trials"]
    sizes = straight["nodes"]
    by = {(r["config"], r["method"], r["nodes"]): r for r in raw}
    configs = list(dict.fromkeys(r["config"] for r in raw))
    methods = [m for m in METHODS if any(r["method"] == m for r in raw)]
    headers = ["config"] + [f"n = {n:,}" for n in sizes]
    rows = [[c] + [" / ".join(straight_cell(by[(c, m, n)]) if (c, m, n) in by else "-"
                              for m in methods) for n in sizes]
            for c in configs]
    ok = sum(r["converged"] for r in raw)
    return "\n".join([
        f"From the straight start: {ok} of {len(raw)} converged; {' / '.join(methods)} "
        "(iterations for centralized, sweeps otherwise; * = a stall escape)", "",
        common.format_table(headers, rows)])


def targets(data: dict[str, Any]) -> list[dict[str, str]]:
    summary = data["summary"]
    out: list[dict[str, str]] = []
    by = {(r["config"], r["method"]): r for r in summary}
    configs = list(dict.fromkeys(r["config"] for r in summary))
    if {"centralized", "distributed"} <= {r["method"] for r in summary}:
        worse = [c for c in configs if by[(c, "distributed")]["success_rate"]
                 < by[(c, "centralized")]["success_rate"]]
        tot = totals(summary)
        out.append({
            "target": "distributed success >= centralized success on every configuration",
            "measured": f"overall distributed {100 * tot['distributed']:.1f}% vs centralized "
                        f"{100 * tot['centralized']:.1f}%",
            "verdict": "met" if not worse else "MISSED on " + ", ".join(
                f"{c} ({100 * by[(c, 'distributed')]['success_rate']:.0f}% < "
                f"{100 * by[(c, 'centralized')]['success_rate']:.0f}%)" for c in worse)})
    straight = data.get("straight")
    if straight and straight["trials"]:
        raw = straight["trials"]
        failed = [r for r in raw if not r["converged"]]
        out.append({
            "target": "every configuration converges from the straight start at n = "
                      + ", ".join(f"{n:,}" for n in straight["nodes"]) + " (issue 14)",
            "measured": f"{len(raw) - len(failed)} of {len(raw)}",
            "verdict": "met" if not failed else "MISSED on " + ", ".join(
                f"{r['config']} n={r['nodes']} {r['method']} ({r['status']})"
                for r in failed)})
    for method in dict.fromkeys(r["method"] for r in summary):
        smooth = [c for c in configs if c in SMOOTH_CONFIGS]
        if not smooth:
            continue
        low = [c for c in smooth if by[(c, method)]["success_rate"] < TARGET_SUCCESS]
        worst = min(by[(c, method)]["success_rate"] for c in smooth)
        out.append({
            "target": f"{method} success >= {100 * TARGET_SUCCESS:.0f}% on each of "
                      f"{','.join(smooth)}",
            "measured": f"lowest {100 * worst:.0f}%",
            "verdict": "met" if not low else "MISSED on " + ", ".join(
                f"{c} ({100 * by[(c, method)]['success_rate']:.0f}%, "
                f"{100 * (TARGET_SUCCESS - by[(c, method)]['success_rate']):.0f} points short)"
                for c in low)})
    return out


# ----------------------------------------------------------------------------- plotting

COLORS = {"centralized": "tab:blue", "distributed": "tab:orange", common.FIRMWARE: "tab:green"}


def plot_success(data: dict[str, Any], path: Path) -> None:
    """Figure 9: success per configuration and method, and the final error distributions."""
    plt = common.pyplot()
    summary = data["summary"]
    configs = list(dict.fromkeys(r["config"] for r in summary))
    methods = list(dict.fromkeys(r["method"] for r in summary))
    by = {(r["config"], r["method"]): r for r in summary}
    fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(configs))
    for i, method in enumerate(methods):
        offset = (i - (len(methods) - 1) / 2) * width
        rates = [100.0 * by[(c, method)]["success_rate"] for c in configs]
        axes[0].bar(x + offset, rates, width, label=method, color=COLORS.get(method))
        for key, ax in (("position_error_m", axes[1]), ("orientation_error_rad", axes[2])):
            values = [[max(r[key], 1e-12) for r in data["trials"]
                       if r["config"] == c and r["method"] == method] for c in configs]
            box = ax.boxplot(values, positions=x + offset, widths=width * 0.8,
                             patch_artist=True, showfliers=True,
                             flierprops={"markersize": 2, "alpha": 0.4})
            for patch in box["boxes"]:
                patch.set_facecolor(COLORS.get(method, "white"))
                patch.set_alpha(0.6)
    axes[0].axhline(100.0 * TARGET_SUCCESS, color="k", lw=0.8, ls="--")
    axes[0].set_ylabel("success [%]")
    axes[0].set_ylim(0, 105)
    axes[0].legend(loc="lower left", fontsize=8)
    p = data["parameters"]
    axes[0].set_title(f"{p['trials']} random starts per configuration, n = {p['nodes']}")
    axes[1].set_ylabel("final position error [m]\n(dashed: tolerance)")
    axes[2].set_ylabel("final orientation error [rad]")
    axes[1].axhline(p["position_tolerance_m"], color="k", lw=0.8, ls="--")
    axes[2].axhline(p["orientation_tolerance_rad"], color="k", lw=0.8, ls="--")
    for ax in axes[1:]:
        ax.set_yscale("log")
        ax.grid(True, which="major", axis="y", alpha=0.3)
    axes[2].set_xticks(x, configs)
    axes[2].set_xlabel("configuration")
    fig.tight_layout()
    savefig(fig, path, dpi=common.DPI)
    plt.close(fig)


def plot_scatter(data: dict[str, Any], path: Path) -> None:
    """Figure 10: the beam shapes of the solutions for configuration g in the x-z and x-y
    planes, one column per method, the goal shape and tip marked."""
    plt = common.pyplot()
    length = data["parameters"]["length_m"]
    rs = [r for r in data["trials"] if r["config"] == SCATTER_CONFIG]
    methods = list(dict.fromkeys(r["method"] for r in rs))
    fig, axes = plt.subplots(2, len(methods), figsize=(4 * len(methods), 6.5), squeeze=False)
    goal = data["goal_shape"]
    goal_pts = kin.frames(goal["kappa"], goal["tau"], length)[:, :3, 3]
    for col, method in enumerate(methods):
        mine = [r for r in rs if r["method"] == method]
        ok = sum(r["converged"] for r in mine)
        for row, (a, b, label) in enumerate(((0, 2, "x-z"), (0, 1, "x-y"))):
            ax = axes[row][col]
            for r in mine:
                pts = kin.frames(r["kappa"], r["tau"], length)[:, :3, 3]
                ax.plot(pts[:, a], pts[:, b], lw=0.6, alpha=0.3,
                        color=COLORS.get(method) if r["converged"] else "tab:red")
                ax.plot(pts[-1, a], pts[-1, b], ".", ms=3,
                        color="k" if r["converged"] else "tab:red")
            ax.plot(goal_pts[:, a], goal_pts[:, b], "k--", lw=1.5, label="configuration g")
            ax.plot(goal_pts[-1, a], goal_pts[-1, b], "k*", ms=12, label="goal tip")
            ax.plot(0, 0, "ks", ms=5)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"{'xyz'[a]} [m]")
            ax.set_ylabel(f"{'xyz'[b]} [m]")
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{method}: {ok}/{len(mine)} converged ({label})")
            if row == 0 and col == 0:
                ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Solutions for configuration {SCATTER_CONFIG} from random starts "
                 "(red = not converged)")
    fig.tight_layout()
    savefig(fig, path, dpi=common.DPI)
    plt.close(fig)
