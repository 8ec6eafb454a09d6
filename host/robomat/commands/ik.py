"""``robomat ik``: solve the inverse kinematics of a beam for a configuration or a goal."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from .. import validate as v
from ..errors import InputError
from ..reference import configurations, ik
from ..reference import kinematics as kin
from ..reference.plotting import Shape, plot_beams

DEFAULT_LENGTH_M = 0.05
#: The largest beam each method solves on this 2-core machine in seconds, and in well
#: under a minute for a hard goal (measured, README "The command line"): centralized 5 s
#: at 100,000 (136 MB); distributed (the Python reference) 4.3 s at 2,000 and 14 s for a
#: hard goal, but 37-100 s at 10,000; generic 3.5-15 s at 1,000 (its finite differences
#: cost n^2 per iteration). symmetric: the distributed reference with the backward pass
#: solving too, about as fast per sweep.
MAX_NODES = {"centralized": 100_000, "distributed": 2_000, "generic": 1_000, "symmetric": 2_000}
DISTRIBUTED = ("distributed", "symmetric")
MAX_WINDOW = 10
MAX_ITERATIONS = 10_000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ik", help="solve the IK for a goal tip pose (float reference)",
                       description="Solve the inverse kinematics of an n-element beam for a goal "
                                   "tip pose: a configuration's tip (a..j) or an explicit pose.")
    limits = "at most " + ", ".join(f"{k:,} with {m}" for m, k in MAX_NODES.items())
    p.add_argument("--nodes", "-n", type=v.int_in(1, max(MAX_NODES.values()), hint=limits),
                   required=True,
                   help=f"number of elements n: {limits}")
    p.add_argument("--length", type=v.float_in(0.0, v.LENGTH_MAX_M, lo_open=True, hi_open=True,
                                               unit="m"),
                   default=DEFAULT_LENGTH_M,
                   help=f"element arc length [m], in (0, {v.LENGTH_MAX_M:g}) (default "
                        f"{DEFAULT_LENGTH_M})")
    p.add_argument("--method", choices=ik.METHODS, default="distributed")
    p.add_argument("--window", type=v.int_in(1, MAX_WINDOW), default=None,
                   help=f"distributed window m, 1..{MAX_WINDOW} and <= n (default 3, or n "
                        "if smaller)")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--config", choices=list(configurations.load()),
                      help="configuration a..j whose tip pose is the goal")
    goal.add_argument("--goal", nargs=3, metavar=("X", "Y", "Z"),
                      type=v.float_in(-v.GOAL_POSITION_MAX_M, v.GOAL_POSITION_MAX_M, unit="m"),
                      help=f"goal tip position [m], each within +-{v.GOAL_POSITION_MAX_M:g}")
    p.add_argument("--rotvec", nargs=3, metavar=("RX", "RY", "RZ"),
                   type=v.float_in(-v.ROTVEC_MAX_RAD, v.ROTVEC_MAX_RAD, unit="rad"),
                   help="goal orientation as a rotation vector [rad], each within +-4 pi (with "
                        "--goal; default: position only unless given)")
    p.add_argument("--planar", action="store_true", help="keep all twists zero (x-z plane)")
    p.add_argument("--position-only", action="store_true", help="ignore the tip orientation")
    p.add_argument("--theta-max", type=v.float_in(0.0, math.pi, lo_open=True, unit="rad"),
                   default=0.5, help="bend limit |kappa*l| per element [rad], in (0, pi] "
                                     "(default 0.5)")
    p.add_argument("--max-iterations", type=v.int_in(1, MAX_ITERATIONS), default=None,
                   help=f"iteration (centralized) or sweep (distributed) cap, 1.."
                        f"{MAX_ITERATIONS:,}")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--plot", type=v.image_file(),
                   help="write start, goal and solution in 3D to this PNG (.pdf, .svg)")
    p.set_defaults(func=run)


def goal_from_args(args: argparse.Namespace) -> tuple[np.ndarray, bool, str]:
    """(goal pose, position_only, description) from --config or --goal/--rotvec."""
    if args.config is not None:
        if args.rotvec is not None:
            raise ValueError("--rotvec goes with --goal, not with --config")
        cfg = configurations.get(args.config)
        return cfg.goal(args.nodes, args.length), args.position_only, f"configuration {cfg.name}"
    values = list(args.goal) + list(args.rotvec or [])
    if not np.all(np.isfinite(values)):
        raise ValueError(f"goal values must be finite numbers, got {values}")
    position_only = args.position_only or args.rotvec is None
    return kin.pose(args.goal, args.rotvec), position_only, "explicit goal"


def check_args(args: argparse.Namespace) -> int:
    """Refusals that depend on two options; returns the window to use."""
    limit = MAX_NODES[args.method]
    if args.nodes > limit:
        raise InputError(f"--nodes {args.nodes} with --method {args.method}: must be in "
                         f"1..{limit:,} (what this method solves in reasonable time; larger "
                         f"beams: --method centralized up to {MAX_NODES['centralized']:,})")
    if args.window is None:
        return min(3, args.nodes)
    if args.window > args.nodes:
        raise InputError(f"--window {args.window} must be in 1..{args.nodes} (at most --nodes)")
    return int(args.window)


def run(args: argparse.Namespace) -> int:
    window = check_args(args)
    goal, position_only, what = goal_from_args(args)
    options = {"theta_max": args.theta_max}
    if args.max_iterations is not None:
        options["max_iterations"] = args.max_iterations
    result = ik.solve(goal, args.nodes, args.length, method=args.method, window=window,
                      planar=args.planar, position_only=position_only, **options)
    if args.plot is not None:
        plot_solution(args.plot, goal, args.nodes, args.length, result,
                      title=f"{what}: {args.method}, n = {args.nodes}")
    if args.json:
        out = result.to_dict()
        out["goal"] = goal.tolist()
        out["position_only"] = position_only
        print(json.dumps(out))
    else:
        print(f"{args.method} IK, n = {args.nodes}, l = {args.length} m, goal = {what}: "
              f"{result.status} after {result.iterations} "
              f"{'sweeps' if args.method in DISTRIBUTED else 'iterations'}")
        print(f"  position error {result.position_error_m:.3e} m, orientation error "
              f"{result.orientation_error_rad:.3e} rad, {result.elapsed_s * 1e3:.1f} ms, "
              f"{result.local_solves} local solves")
        if args.method in DISTRIBUTED:
            print(f"  {result.messages} messages, {result.bytes} bytes between nodes")
        if args.plot is not None:
            print(f"  plot written to {args.plot}")
    return 0 if result.converged else 1


def plot_solution(path: Path, goal: np.ndarray, n: int, length: float, result: ik.IKResult,
                  title: str = "") -> Path:
    """Start (straight), goal frame and solution of an IK run in 3D."""
    shapes = [Shape("start", np.zeros(n), np.zeros(n), "--", "0.6"),
              Shape(f"solution ({result.status})", result.kappa, result.tau, "-", "C0")]
    return plot_beams(path, shapes, length, goal=goal, title=title)
