"""``robomat bench wire``: passes over the chain of the beam's IK, in the forward-only
schedule and in the symmetric one the firmware runs (issue 13 item 3).

Issue 13 item 3 asks for the 1,000-node IK at 115200 baud in at most 6 s of simulated time.
On the UART chain a pass (one message per link, base to tip or back) costs about
(n - 1) x (frame bytes) x 10 / baud: every node has to receive a whole frame before it can
compute and send its own, so the passes of a solve add up. This script counts passes, which
is what the wire time is made of, for two schedules of the same window solve
(``robomat.reference.ik.Node._solve_window``, the float reference):

* ``forward-only``: ``robomat.reference.ik.solve(method="distributed")`` from straight: the
  goal, with the first forward pass right behind it (the straight start), then per sweep a
  forward pass that solves and a backward pass that only carries: 1 + 2 x sweeps passes, of
  which the goal's costs nothing extra (it keeps ahead of the first forward frames); the
  frames IK_PREFIX / IK_SUFFIX (their planar forms for a planar solve).
* ``symmetric``: ``robomat.reference.ik.solve(method="symmetric")``
  (:mod:`robomat.reference.ik_symmetric`, the firmware's default): every pass solves, the
  backward pass node j's window j-m+1 .. j with the prefix the last forward pass left and
  the fresh suffix, so both passes are exact block-coordinate steps on the true cost. The
  tip measures after every forward pass, node 0 after every backward pass; a solve the tip
  finds done ends with a short pass that only says so. The frames IK_FORWARD / IK_BACKWARD
  / IK_DONE (planar forms: 24-bit pose fields and bends, 16-bit hints).

It prints the passes per configuration and n and the wire time each schedule's frames take
(docs/node.md "The IK over the wire"); ``robomat bench sim`` measures the simulated chain.

    robomat bench wire [--quick] [--sizes N ...] [--configs a ...] [--spatial]
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from .. import facts, firmware
from .. import protocol as P
from ..reference import configurations, ik, ik_symmetric
from ..reference.ik_problem import IKOptions, _finish, _problem
from . import common, goals

NAME = "wire"
HELP = "passes and wire time of the beam's IK: forward-only vs every pass solving"
SIZES = (10, 30, 100, 300, 1000)
QUICK_SIZES = (10, 30)
QUICK_CONFIGS = ("a", "g")
RANDOM_GOALS = 4
TARGET_S = 6.0  # issue 13: n = 1,000, configuration c, 115200 baud

LENGTH_M = 0.05
WINDOW = 3
BAUD = 115200
FRAME_OVERHEAD_BYTES = 5  # len, seq, crc16, sync (docs/protocol.md)


def forward_only_frame(kind: str, planar: bool) -> int:
    """Frame bytes of one of the forward-only schedule's pass messages (shared/protocol.json):
    the planar forms for a planar solve, whose passes are exactly planar."""
    name = {"goal": "IK_GOAL", "forward": "IK_PREFIX", "backward": "IK_SUFFIX"}[kind]
    if planar and kind != "goal":
        name += "_PLANAR"
    return P.frame_size(name, 0 if kind == "goal" else WINDOW - 1)


def symmetric_frame(kind: str, planar: bool) -> int:
    """Frame bytes of one of the symmetric schedule's messages (shared/protocol.json, what
    the firmware sends): IK_FORWARD / IK_BACKWARD, in their planar forms (24-bit pose
    fields and bends, 16-bit hints) for a planar solve, IK_DONE, and the goal (IK_GOAL_PLANAR
    for a planar one)."""
    form = "_PLANAR" if planar else ""
    name = {"goal": "IK_GOAL" + form, "forward": "IK_FORWARD" + form,
            "backward": "IK_BACKWARD" + form, "carry forward": "IK_FORWARD" + form,
            "carry backward": "IK_BACKWARD" + form, "done": "IK_DONE"}[kind]
    return P.frame_size(name)


def symmetric_wire_s(n: int, passes: list[str], planar: bool) -> float:
    """The passes' wire time; the first forward pass goes at the pace of the larger of its
    frame and the goal's, which it follows down the chain."""
    first = max(symmetric_frame("goal", planar), symmetric_frame("forward", planar))
    return sum(pass_seconds(n, first if k == 0 else symmetric_frame(kind, planar))
               for k, kind in enumerate(passes))


def pass_seconds(n: int, frame_bytes: int) -> float:
    return (n - 1) * frame_bytes * 10 / BAUD


def symmetric(goal: np.ndarray, n: int, planar: bool,
              max_sweeps: int) -> tuple[str, list[str]]:
    """``robomat.reference.ik_symmetric``'s solve from straight: (status, the passes it
    took: "forward", "backward", "done")."""
    opts = IKOptions(planar=planar)
    prob = _problem(goal, n, LENGTH_M, opts)
    passes: list[str] = []
    k, t, converged, stalled, *_ = ik_symmetric.solve_symmetric(
        prob, np.zeros(n), np.zeros(n), min(WINDOW, n), opts, max_sweeps,
        facts.IK_DEFAULT_STALL_SWEEPS, passes)
    return _finish(prob, k, t, converged, stalled, goal, n, LENGTH_M)[1], passes


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=common.positive_int, nargs="+", default=None,
                        help=f"beam sizes n (default {' '.join(map(str, SIZES))})")
    parser.add_argument("--configs", nargs="+", default=None,
                        help="configurations (default a-j; --quick: a g)")
    parser.add_argument("--random", type=common.non_negative_int, default=None, metavar="K",
                        help=f"also K random reachable goals per n (robomat.bench.goals."
                             f"random_goal; default {RANDOM_GOALS}, --quick 0)")
    parser.add_argument("--spatial", action="store_true",
                        help="3D goals (default: planar, the tabletop beam of robomat sim)")
    parser.add_argument("--max-sweeps", type=common.positive_int,
                        default=facts.IK_DEFAULT_MAX_SWEEPS)


def goal_of(name: str, n: int, planar: bool) -> np.ndarray:
    """A configuration's tip pose, or for "random k" the k-th random reachable goal at n
    (the tip of a random configuration within the bend limit)."""
    if name.startswith("random "):
        k = int(name.split()[1])
        return goals.random_goal(goals.trial_rng(0, n, k), n, LENGTH_M, planar=planar).pose
    return configurations.get(name).goal(n, LENGTH_M)


def trial(n: int, name: str, planar: bool, max_sweeps: int) -> dict[str, Any]:
    """One goal at one n, from straight: the forward-only sweeps and passes, the symmetric
    schedule's (robomat.reference.ik_symmetric), and the wire time of each at 115200 baud."""
    goal = goal_of(name, n, planar)
    fwd = ik.solve(goal, n, LENGTH_M, planar=planar)
    t_fwd = fwd.iterations * pass_seconds(n, forward_only_frame("forward", planar)
                                              + forward_only_frame("backward", planar))
    status, passes = symmetric(goal, n, planar, max_sweeps)
    t_sym = symmetric_wire_s(n, passes, planar)
    # the firmware's sweeps for the same goal, both schedules (the C chain driver)
    fw = [firmware.solve_distributed(goal, n, LENGTH_M, planar=planar, symmetric=sym,
                                     max_iterations=max_sweeps) for sym in (True, False)]
    return {"n": n, "config": name, "planar": planar, "forward_only_status": fwd.status,
            "forward_only_sweeps": fwd.iterations,
            "forward_only_passes": 1 + 2 * fwd.iterations,
            "forward_only_wire_s": t_fwd, "symmetric_status": status,
            "symmetric_passes": sum(p in ("forward", "backward") for p in passes),
            "symmetric_all_passes": len(passes),
            "symmetric_sweeps": len(passes) // 2, "symmetric_wire_s": t_sym,
            "firmware_symmetric_sweeps": fw[0].iterations,
            "firmware_symmetric_status": fw[0].status,
            "firmware_forward_only_sweeps": fw[1].iterations,
            "firmware_forward_only_status": fw[1].status}


def run(args: argparse.Namespace) -> int:
    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    names = args.configs or (QUICK_CONFIGS if args.quick else sorted(configurations.load()))
    for name in names:
        configurations.get(name)  # ValueError names an unknown one before any work
    randoms = args.random if args.random is not None else (0 if args.quick else RANDOM_GOALS)
    names = list(names) + [f"random {k}" for k in range(randoms)]
    planar = not args.spatial
    progress = common.Progress(len(sizes) * len(names), "bench wire",
                               work_total=float(sum(sizes) * len(names)))
    rows = []
    for n in sizes:
        for name in names:
            rows.append(trial(n, name, planar, args.max_sweeps))
            progress.step(f"n={n} {name}", work=float(n))
    print(common.format_table(
        ["n", "config", "forward-only: sweeps", "forward-only: passes",
         "symmetric: solving of all passes",
         "forward-only [s]", "symmetric [s]", "firmware sweeps: symmetric / forward-only"],
        [[r["n"], r["config"], _count(r["forward_only_sweeps"], r["forward_only_status"]),
          r["forward_only_passes"],
          _count(f"{r['symmetric_passes']} of {r['symmetric_all_passes']}",
                 r["symmetric_status"]),
          f"{r['forward_only_wire_s']:.2f}", f"{r['symmetric_wire_s']:.2f}",
          f"{r['firmware_symmetric_sweeps']} / {r['firmware_forward_only_sweeps']}"]
         for r in rows]))
    print(f"\nwire time = passes x (n - 1) x frame bytes x 10 / {BAUD} baud (the goal keeps "
          f"ahead of the first forward frames); target {TARGET_S:g} s at n = 1,000, "
          "configuration c")
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_json(args.out / "wire.json", {
        "environment": common.environment(), "planar": planar, "baud": BAUD,
        "frames": {"forward_only": {k: forward_only_frame(k, planar)
                                    for k in ("goal", "forward", "backward")},
                   "symmetric": {k: symmetric_frame(k, planar)
                                 for k in ("goal", "forward", "backward", "done")}},
        "trials": rows})
    _plot(args.out / "wire.png", rows)
    return 0


def _count(count: int | str, status: str) -> str:
    """A pass or sweep count, with the status when the solve did not converge."""
    return str(count) + ("" if status == "converged" else f" ({status})")


def _plot(path: Any, rows: list[dict[str, Any]]) -> None:
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    sizes = sorted({r["n"] for r in rows})
    for key, label, marker in (
            ("forward_only_wire_s", "forward-only: solving forward, carrying backward", "o"),
            ("symmetric_wire_s", "every pass solving (the firmware's default)", "s")):
        med = [common.median(r[key] for r in rows if r["n"] == n) for n in sizes]
        ax.loglog(sizes, med, marker=marker, label=f"{label} (median of the configurations)")
    ax.axhline(TARGET_S, color="grey", ls="--", lw=1,
               label=f"issue 13's target at n = 1,000: {TARGET_S:g} s")
    ax.set_xlabel("elements n")
    ax.set_ylabel(f"IK wire time at {BAUD} baud [s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
