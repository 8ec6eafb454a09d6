"""``robomat bench scaling``: time and work of the IK against the number of elements n
(the paper's Figure 8).

For every n, ``trials`` random reachable goals (:func:`.goals.random_goal`: the tip pose
of a smooth configuration whose total bend is 1-2 rad whatever n) are solved from a
straight start by each method. Reported per (n, method): success rate, median time to
solve, iterations (centralized) or sweeps (distributed, firmware), local solves, local
solves per node per sweep, time per iteration or sweep. Fitted growth exponents (slope of
log time against log n over n = 100..10,000): centralized time per iteration and the
distributed time to converge.

A (method, n) cell stops after ``--budget-s`` seconds of solving, with at least one trial
(the Python reference of the distributed method spends about a millisecond per local
solve, so n = 10,000 takes minutes per goal); the table says how many trials ran.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from ..validate import savefig
from . import common, goals

NAME = "scaling"
HELP = "IK time and work against the number of elements (Figure 8)"

SIZES = (10, 30, 100, 300, 1000, 3000, 10_000)
QUICK_SIZES = (10, 30, 100)
METHODS = ("centralized", "distributed", "generic", common.FIRMWARE)
TRIALS = 5
QUICK_TRIALS = 2
#: The finite-difference + pseudoinverse solver is O(n^2) per iteration and more: only
#: small n show its growth curve.
GENERIC_MAX_N = 300
BUDGET_S = 300.0
LENGTH_M = 0.05
#: The exponents are fitted over this range of n (small n is dominated by fixed costs).
FIT_RANGE = (100, 10_000)

#: Targets of issue 2 (reported, never asserted).
TARGET_CENTRALIZED_PER_ITERATION_EXPONENT = 1.2
TARGET_DISTRIBUTED_EXPONENT = 1.3
TARGET_FIRMWARE_10K_S = 2.0


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=common.positive_int, nargs="+", default=None,
                        help=f"numbers of elements (default {' '.join(map(str, SIZES))}; "
                             f"--quick: {' '.join(map(str, QUICK_SIZES))})")
    parser.add_argument("--methods", nargs="+", default=list(METHODS),
                        help=f"methods to run (default: {' '.join(METHODS)}; 'firmware' is "
                             "skipped with a note until robomat.firmware.solve_distributed "
                             "exists)")
    parser.add_argument("--length", type=float, default=LENGTH_M,
                        help=f"element arc length [m] (default {LENGTH_M})")
    parser.add_argument("--window", type=common.positive_int, default=3,
                        help="distributed window m (default 3)")
    parser.add_argument("--generic-max-n", type=int, default=GENERIC_MAX_N,
                        help=f"largest n for the generic method (default {GENERIC_MAX_N})")
    parser.add_argument("--budget-s", type=float, default=BUDGET_S,
                        help=f"solve time per (method, n) after which no further trial starts "
                             f"(default {BUDGET_S:.0f} s; at least one trial runs)")
    parser.add_argument("--planar", action="store_true", help="planar goals and solves")
    parser.add_argument("--merge", type=Path, default=None, metavar="JSON",
                        help="also report the trials of the methods NOT run now from an "
                             "earlier scaling.json of the same seed, length, window and "
                             "planarity (the same goals): e.g. re-measure only "
                             "--methods firmware and keep the float reference's hour of "
                             "trials")


def run(args: argparse.Namespace) -> int:
    sizes = sorted(set(args.sizes or (QUICK_SIZES if args.quick else SIZES)))
    trials = args.trials or (QUICK_TRIALS if args.quick else TRIALS)
    methods = common.parse_methods(args.methods, METHODS)
    common.check_seed_and_length(args)
    if not args.budget_s > 0:
        raise ValueError(f"--budget-s must be > 0 s, got {args.budget_s}")
    if args.window > min(sizes):
        raise ValueError(f"--window {args.window} is larger than the smallest n = {min(sizes)}")
    earlier = None
    if args.merge is not None:
        try:
            earlier = json.loads(args.merge.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"--merge {args.merge}: cannot read it: {exc}") from None
        check_mergeable(earlier, {"seed": args.seed, "length_m": args.length,
                                  "window": args.window, "planar": args.planar},
                        str(args.merge))
    data = measure(sizes, methods, trials, args.seed, args.length, args.window,
                   args.generic_max_n, args.budget_s, args.planar)
    data["argv"] = sys.argv[1:]
    if earlier is not None:
        data = merge(data, earlier, str(args.merge))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    common.write_json(out / "scaling.json", data)
    plot(data, out / "scaling.png")
    print(report(data))
    print(f"\nwrote {out / 'scaling.json'} and {out / 'scaling.png'}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- measuring


def measure(sizes: list[int], methods: list[str], trials: int, seed: int, length: float,
            window: int, generic_max_n: int, budget_s: float,
            planar: bool = False) -> dict[str, Any]:
    """Run the trials; returns the JSON document (raw trials, summary, exponents)."""
    solvers, skipped = common.load_solvers(methods, window, length, planar)
    cells = [(n, m) for n in sizes for m in solvers
             if not (m == "generic" and n > generic_max_n)]
    progress = common.Progress(len(cells) * trials, NAME,
                               work_total=trials * sum(_work(m, n) for n, m in cells))
    for method, why in skipped.items():
        progress.note(f"{NAME}: skipping {method}: {why}")
    raw: list[dict[str, Any]] = []
    for n in sizes:
        problems = [goals.random_goal(goals.trial_rng(seed, n, t), n, length, planar=planar)
                    for t in range(trials)]
        for method, solver in solvers.items():
            if method == "generic" and n > generic_max_n:
                continue
            spent = 0.0
            for t, goal in enumerate(problems):
                if t > 0 and spent >= budget_s:
                    progress.note(f"{NAME}: {method} n={n}: budget of {budget_s:.0f} s used "
                                  f"after {t} trial(s)")
                    progress.step(count=trials - t, work=(trials - t) * _work(method, n))
                    break
                wall = time.perf_counter()
                res = common.solve_with(method, solver, goal.pose, n, length, window,
                                        planar=planar)
                spent += time.perf_counter() - wall
                rec = {"n": n, "method": method, "trial": t,
                       "total_bend_rad": goal.total_bend_rad,
                       "total_twist_rad": goal.total_twist_rad, **common.result_record(res)}
                rec.update(derived(rec, window))
                raw.append(rec)
                progress.step(f"{method} n={n} {res.status} {common.format_time(res.elapsed_s)}",
                              work=_work(method, n))
    summary = summarise(raw)
    return {
        "bench": NAME,
        "parameters": {"sizes": sizes, "methods": methods, "trials": trials, "seed": seed,
                       "length_m": length, "window": window, "generic_max_n": generic_max_n,
                       "budget_s": budget_s, "planar": planar, "start": "straight",
                       "total_bend_rad": list(goals.TOTAL_BEND_RAD),
                       "total_twist_rad": list(goals.TOTAL_TWIST_RAD),
                       "fit_range": list(FIT_RANGE)},
        "environment": common.environment(),
        "skipped": skipped,
        "summary": summary,
        "exponents": exponents(summary),
        "trials": raw,
    }


def _work(method: str, n: int) -> float:
    """Rough relative cost of one trial, for the ETA only (measured on the float reference:
    a distributed local solve ~ 1 ms, a centralized iteration ~ 1 us per element)."""
    if method == "generic":
        return 1e-2 * n * n
    if method == "distributed":
        return 10.0 * n
    return 0.05 * n


def check_mergeable(earlier: dict[str, Any], parameters: dict[str, Any], source: str) -> None:
    """ValueError unless ``earlier`` solved the same goals (seed, length, window, planar)."""
    theirs = earlier.get("parameters", {}) if isinstance(earlier, dict) else {}
    for key in ("seed", "length_m", "window", "planar"):
        if theirs.get(key) != parameters[key]:
            raise ValueError(f"--merge {source}: its {key} is {theirs.get(key)!r}, this "
                             f"run's is {parameters[key]!r} (the goals would differ)")


def merge(data: dict[str, Any], earlier: dict[str, Any], source: str) -> dict[str, Any]:
    """``data`` plus the trials of ``earlier`` whose method ``data`` did not measure."""
    check_mergeable(earlier, data["parameters"], source)
    measured = {t["method"] for t in data["trials"]}
    taken = [t for t in earlier.get("trials", []) if t["method"] not in measured]
    methods = list(dict.fromkeys(t["method"] for t in taken))
    out = dict(data)
    out["trials"] = data["trials"] + taken
    out["skipped"] = {m: why for m, why in data["skipped"].items() if m not in methods}
    out["summary"] = summarise(out["trials"])
    out["exponents"] = exponents(out["summary"])
    out["merged_from"] = {"file": source, "methods": methods,
                          "environment": earlier.get("environment"),
                          "argv": earlier.get("argv")}
    return out


def derived(rec: dict[str, Any], window: int) -> dict[str, float | None]:
    """Per-trial figures derived from the IKResult fields."""
    n, its = rec["n"], rec["iterations"]
    distributed = rec["method"] in ("distributed", common.FIRMWARE)
    per_iter = rec["elapsed_s"] / its if its > 0 else None
    per_node = rec["local_solves"] / (n * its) if distributed and its > 0 else None
    return {"time_per_iteration_s": per_iter, "local_solves_per_node_per_sweep": per_node}


def summarise(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (n, method): medians over trials (time to converge over converged ones)."""
    rows = []
    keys = sorted({(r["n"], r["method"]) for r in raw},
                  key=lambda k: (k[0], METHODS.index(k[1]) if k[1] in METHODS else 99))
    for n, method in keys:
        rs = [r for r in raw if r["n"] == n and r["method"] == method]
        ok = [r for r in rs if r["converged"]]
        rows.append({
            "n": n, "method": method, "trials": len(rs), "converged": len(ok),
            "success_rate": len(ok) / len(rs),
            "statuses": dict(Counter(r["status"] for r in rs)),
            "median_time_s": common.median(r["elapsed_s"] for r in rs),
            "median_time_converged_s": common.median(r["elapsed_s"] for r in ok),
            "max_time_s": max(r["elapsed_s"] for r in rs),
            "median_iterations": common.median(r["iterations"] for r in rs),
            "median_local_solves": common.median(r["local_solves"] for r in rs),
            "median_local_solves_per_node_per_sweep": common.median(
                r["local_solves_per_node_per_sweep"] for r in rs
                if r["local_solves_per_node_per_sweep"] is not None),
            "median_time_per_iteration_s": common.median(
                r["time_per_iteration_s"] for r in rs if r["time_per_iteration_s"] is not None),
            "median_position_error_m": common.median(r["position_error_m"] for r in rs),
            "median_orientation_error_rad": common.median(r["orientation_error_rad"] for r in rs),
            "median_messages": common.median(r["messages"] for r in rs),
            "median_bytes": common.median(r["bytes"] for r in rs),
            "median_tail_rate_failed": common.median(
                r["tail_rate"] for r in rs if not r["converged"] and r.get("tail_rate")),
        })
    return rows


def exponents(summary: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per method: fitted slopes against log n over FIT_RANGE of the median time to converge
    (converged trials only; ``converged_sizes`` says which n had any), the median time of
    all trials (failures run to the iteration cap), the time per iteration and iterations."""
    out: dict[str, dict[str, Any]] = {}
    lo, hi = FIT_RANGE
    for method in dict.fromkeys(r["method"] for r in summary):
        rows = [r for r in summary if r["method"] == method]
        ns = [r["n"] for r in rows]
        out[method] = {
            "time_to_converge": common.fit_exponent(
                ns, [r["median_time_converged_s"] for r in rows], *FIT_RANGE),
            "converged_sizes": [r["n"] for r in rows if lo <= r["n"] <= hi
                                and math.isfinite(r["median_time_converged_s"])],
            "time_all_trials": common.fit_exponent(
                ns, [r["median_time_s"] for r in rows], *FIT_RANGE),
            "time_per_iteration": common.fit_exponent(
                ns, [r["median_time_per_iteration_s"] for r in rows], *FIT_RANGE),
            "iterations": common.fit_exponent(
                ns, [r["median_iterations"] for r in rows], *FIT_RANGE),
        }
    return out


# ---------------------------------------------------------------------------- reporting


def report(data: dict[str, Any]) -> str:
    """The table, the exponents, the targets (markdown, for stdout and the README)."""
    headers = ["n", "method", "ok", "median time", "iters/sweeps", "local solves",
               "solves/node/sweep", "time/iter", "median pos err [m]", "median ori err [rad]",
               "statuses"]
    rows = []
    for r in data["summary"]:
        distributed = r["method"] in ("distributed", common.FIRMWARE)
        rows.append([
            r["n"], r["method"], f"{r['converged']}/{r['trials']}",
            common.format_time(r["median_time_s"]), _num(r["median_iterations"]),
            _num(r["median_local_solves"]),
            f"{r['median_local_solves_per_node_per_sweep']:.3f}" if distributed
            and math.isfinite(r["median_local_solves_per_node_per_sweep"]) else "-",
            common.format_time(r["median_time_per_iteration_s"]),
            f"{r['median_position_error_m']:.1e}", f"{r['median_orientation_error_rad']:.1e}",
            " ".join(f"{k}:{v}" for k, v in sorted(r["statuses"].items())),
        ])
    lines = [common.format_table(headers, rows), ""]
    for method, why in data["skipped"].items():
        lines += [f"{method}: skipped ({why})", ""]
    lo, hi = data["parameters"]["fit_range"]
    exp_rows = [[m, _exp(e["time_to_converge"]) + _sizes(e.get("converged_sizes"), lo, hi),
                 _exp(e.get("time_all_trials")), _exp(e["time_per_iteration"]),
                 _exp(e["iterations"])] for m, e in data["exponents"].items()]
    lines += [f"Fitted growth exponents (slope of log median against log n, n = {lo}..{hi}):",
              "", common.format_table(["method", "time to converge (converged trials)",
                                       "time, all trials", "time per iteration",
                                       "iterations"], exp_rows), ""]
    lines += ["Targets (issue 2):", ""]
    lines += [f"- {t['target']}: {t['measured']} -> {t['verdict']}" for t in targets(data)]
    return "\n".join(lines)


def targets(data: dict[str, Any]) -> list[dict[str, str]]:
    """Each target of issue 2 this bench can judge, with what was measured."""
    exps = data["exponents"]
    out = []

    def judge(target: str, value: float | None, limit: float, fmt: str = "{:.2f}") -> None:
        if value is None:
            out.append({"target": target, "measured": "not measured", "verdict": "n/a"})
        else:
            out.append({"target": target, "measured": fmt.format(value),
                        "verdict": "met" if value <= limit else
                        f"MISSED by {fmt.format(value - limit)}"})

    judge(f"centralized time per iteration exponent <= "
          f"{TARGET_CENTRALIZED_PER_ITERATION_EXPONENT}",
          exps.get("centralized", {}).get("time_per_iteration"),
          TARGET_CENTRALIZED_PER_ITERATION_EXPONENT)
    judge(f"distributed time-to-converge exponent <= {TARGET_DISTRIBUTED_EXPONENT}",
          exps.get("distributed", {}).get("time_to_converge"), TARGET_DISTRIBUTED_EXPONENT)
    for method in ("distributed", common.FIRMWARE):
        per_node = [r["median_local_solves_per_node_per_sweep"] for r in data["summary"]
                    if r["method"] == method
                    and math.isfinite(r["median_local_solves_per_node_per_sweep"])]
        if per_node:
            out.append({"target": f"{method} local solves per node per sweep constant in n",
                        "measured": f"{min(per_node):.3f}..{max(per_node):.3f}",
                        "verdict": "met" if max(per_node) <= 1.0 + 1e-12 else "MISSED"})
    big = [r for r in data["summary"] if r["method"] == common.FIRMWARE and r["n"] == 10_000]
    if big:
        judge(f"firmware distributed solve at n = 10,000 under {TARGET_FIRMWARE_10K_S:g} s "
              "(median)", big[0]["median_time_s"], TARGET_FIRMWARE_10K_S, "{:.2f} s")
    elif common.FIRMWARE in data["skipped"]:
        out.append({"target": f"firmware distributed solve at n = 10,000 under "
                              f"{TARGET_FIRMWARE_10K_S:g} s",
                    "measured": "not measured", "verdict": data["skipped"][common.FIRMWARE]})
    return out


def _num(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.0f}" if value == int(value) else f"{value:.1f}"


def _sizes(sizes: list[int] | None, lo: int, hi: int) -> str:
    """Which n a converged-only fit rests on, when that is not the whole range."""
    if not sizes or (min(sizes) <= lo and max(sizes) >= hi):
        return ""
    return f" (n = {min(sizes)}..{max(sizes)} only)"


def _exp(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


# ----------------------------------------------------------------------------- plotting

COLORS = {"centralized": "tab:blue", "distributed": "tab:orange", "generic": "tab:gray",
          common.FIRMWARE: "tab:green"}


def plot(data: dict[str, Any], path: Path) -> None:
    """Log-log: time to solve, time per iteration/sweep and iterations against n."""
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    panels = [("elapsed_s", "time to solve [s]"),
              ("time_per_iteration_s", "time per iteration / sweep [s]"),
              ("iterations", "iterations / sweeps")]
    for ax, (key, label) in zip(axes, panels, strict=True):
        for method in dict.fromkeys(r["method"] for r in data["trials"]):
            rs = [r for r in data["trials"] if r["method"] == method and r[key]]
            if not rs:
                continue
            color = COLORS.get(method, None)
            ok = [r for r in rs if r["converged"]]
            bad = [r for r in rs if not r["converged"]]
            ax.scatter([r["n"] for r in ok], [r[key] for r in ok], s=12, alpha=0.5,
                       color=color)
            if bad:
                ax.scatter([r["n"] for r in bad], [r[key] for r in bad], s=24, marker="x",
                           color=color)
            ns = sorted({r["n"] for r in rs})
            med = [common.median(r[key] for r in rs if r["n"] == n) for n in ns]
            exp = common.fit_exponent(ns, med, *data["parameters"]["fit_range"])
            tag = f" (slope {exp:.2f})" if exp is not None and key != "iterations" else ""
            ax.plot(ns, med, "-o", ms=4, color=color, label=f"{method}{tag}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("elements n")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("IK scaling from a straight start to random reachable goals "
                 "(median line; dots = trials, x = not converged)")
    fig.tight_layout()
    savefig(fig, path, dpi=common.DPI)
    plt.close(fig)
