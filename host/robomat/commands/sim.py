"""``robomat sim``: the N-node firmware simulation, end to end.

Enumerate the chain, calibrate (or load a calibration file) and upload the tables, send
the goal, solve the IK on the simulated MCUs, then change the beam's shape physically with
tendon sequencing, until done. Progress goes to stderr; ``--json`` prints one object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import validate as v
from ..errors import InputError, RobomatError
from ..hardware import calibration as calib
from ..hardware import calibstore
from ..reference import configurations
from ..reference import kinematics as kin
from ..reference.plotting import pyplot
from ..sim.image import cli as image_cli

DEFAULT_LENGTH_M = 0.05


#: Measured on this 2-core machine (README "The command line"): 1,000 nodes enumerate and
#: solve the IK over the UART chain in 7 s wall (--ik-only); a whole shape change takes
#: 8 s at 100 nodes, 90 s at 200, 3 min at 300 and 9 min at 1,000, so a shape change
#: stops at 200. The CAN bus saturates at 300 anyway (docs/sim.md).
MAX_NODES = 1000
MAX_SHAPE_NODES = 200
MAX_HOLD_S = 3600.0
#: Slower than 1/100 of real time, a served beam looks dead to the console's timeouts.
MIN_SPEED, MAX_SPEED = 0.01, 1000.0
PTY_ONLY = ("sensor_fault", "speed")
NOT_WITH_PTY = {"config": "--config", "goal": "--goal", "rotvec": "--rotvec",
                "calibration": "--calibration", "save_calibration": "--save-calibration",
                "ik_only": "--ik-only", "hold_s": "--hold-s", "json": "--json", "plot": "--plot",
                "flash_dir": "--flash-dir"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run N copies of the firmware on a simulated beam",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nodes", "-n", type=v.int_in(1, MAX_NODES), default=10,
                   help=f"number of elements, 1..{MAX_SHAPE_NODES} for a shape change, "
                        f"1..{MAX_NODES:,} with --ik-only or --pty (default 10)")
    goal = p.add_mutually_exclusive_group()
    goal.add_argument("--config", choices=list(configurations.load()),
                      help="configuration a..j whose tip pose is the goal "
                           "(planar ones: a, b, d, g; default g)")
    goal.add_argument("--goal", nargs=3, metavar=("X", "Y", "Z"),
                      type=v.float_in(-v.GOAL_POSITION_MAX_M, v.GOAL_POSITION_MAX_M, unit="m"),
                      help="goal tip position [m] (in the x-z plane: Y = 0)")
    p.add_argument("--rotvec", nargs=3, metavar=("RX", "RY", "RZ"),
                   type=v.float_in(-v.ROTVEC_MAX_RAD, v.ROTVEC_MAX_RAD, unit="rad"),
                   help="goal orientation as a rotation vector [rad] (about y only)")
    p.add_argument("--bus", choices=("uart", "can"), default="uart",
                   help="link between the nodes: UART chain (default) or one CAN bus")
    p.add_argument("--seed", type=v.int_in(0, v.SEED_MAX), default=0,
                   help="seed of the beam's manufacturing, ADC noise and link faults "
                        f"(0..{v.SEED_MAX})")
    p.add_argument("--calibration", type=v.input_file,
                   help="load calibration tables from this file instead of calibrating")
    p.add_argument("--save-calibration", type=v.output_file(),
                   help="save the calibration made for this run to this file")
    p.add_argument("--flash-dir", type=calibstore.flash_dir_arg, default=None, metavar="DIR",
                   help="keep the nodes' calibration flash in DIR across runs, one file per "
                        "node: nodes that hold a stored calibration boot with it and the run "
                        "uses it instead of calibrating (unless --calibration is given); the "
                        "tables this run uploads are stored there")
    p.add_argument("--ik-only", action="store_true",
                   help="stop after the IK (no physical shape change)")
    p.add_argument("--hold-s", type=v.float_in(0.0, MAX_HOLD_S, unit="s"), default=None,
                   help=f"how long elements stay at their setpoint before cooling [s], "
                        f"0..{MAX_HOLD_S:g}")
    p.add_argument("--link-faults", type=link_faults, default=None,
                   help="fault rates on every link, e.g. corrupt=0.01,drop=0.01,duplicate=0 "
                        "(rates in 0..1, delay_us 0..1000000)")
    p.add_argument("--stop-node", metavar="I@T", type=v.node_at_time,
                   help="node I stops answering at simulated time T [s] (fault drill)")
    p.add_argument("--reset-node", metavar="I@T", type=v.node_at_time,
                   help="node I resets at simulated time T [s] (fault drill)")
    p.add_argument("--pty", action="store_true",
                   help="serve the simulated base node on a pseudo-terminal instead "
                        "(with --nodes, --bus, --seed, --link-faults, --stop-node, "
                        "--reset-node, --speed, --sensor-fault)")
    p.add_argument("--sensor-fault", metavar="I@T1:T2", type=v.node_window,
                   help="with --pty: node I's thermistor is open from T1 to T2 simulated "
                        "seconds (a fault drill for the console)")
    p.add_argument("--speed", type=v.float_in(MIN_SPEED, MAX_SPEED), default=None,
                   help=f"with --pty: simulated seconds per wall second, {MIN_SPEED:g}.."
                        f"{MAX_SPEED:g} (default 1)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    image_cli.add_arguments(p)
    p.add_argument("--plot", type=v.image_file(),
                   help="write start, goal and final shapes and the temperatures here")
    p.set_defaults(func=run)


def _goal(args: argparse.Namespace) -> tuple[np.ndarray, str, np.ndarray | None]:
    """(goal pose, description, the configuration's own curvatures if any)."""
    if args.goal is None:
        name = args.config or "g"
        if args.rotvec is not None:
            raise InputError("--rotvec goes with --goal, not with --config")
        cfg = configurations.get(name)
        kappa, tau = cfg.profile(args.nodes, DEFAULT_LENGTH_M)
        if np.any(tau != 0.0) and not args.ik_only:
            planar = [c for c, cfg_ in configurations.load().items()
                      if not np.any(cfg_.profile(4, DEFAULT_LENGTH_M)[1])]
            raise InputError(f"configuration {name} has twist, but the simulated tabletop "
                             f"beam is planar (its twist is fixed at 0 by the build): "
                             f"choose one of {', '.join(planar)}, or add --ik-only to "
                             f"solve it in 3-D on the MCUs without the shape change")
        return cfg.goal(args.nodes, DEFAULT_LENGTH_M), f"configuration {name}", kappa
    if abs(args.goal[1]) > 1e-9 and not args.ik_only:
        raise InputError(f"goal Y = {args.goal[1]} m: the simulated beam is planar "
                         f"(x-z plane), so Y must be 0")
    if args.rotvec is not None and not args.ik_only and (abs(args.rotvec[0]) > 1e-9
                                                         or abs(args.rotvec[2]) > 1e-9):
        raise InputError(f"--rotvec {args.rotvec}: a planar beam's tip only turns about y "
                         f"(RX = RZ = 0)")
    return kin.pose(args.goal, args.rotvec), "explicit goal", None


def goal_kappa_planar(goal: np.ndarray) -> bool:
    """True if the goal pose lies in the x-z plane and turns only about y."""
    return bool(abs(goal[1, 3]) < 1e-12 and np.allclose(goal[:3, 1], [0.0, 1.0, 0.0]))


def link_faults(text: str) -> Any:
    """argparse type of --link-faults: ``NAME=RATE,...`` -> LinkFaults (None if empty)."""
    from ..sim.links import LinkFaults

    if not text.strip():
        return None
    names = [f for f in LinkFaults.__dataclass_fields__]
    rates: dict[str, Any] = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if key not in names or not sep:
            raise argparse.ArgumentTypeError(
                f"{part!r} must be NAME=NUMBER with NAME one of {', '.join(names)}")
        try:
            if key == "delay_us":
                rates[key] = v.check_int(key, value, 0, 1_000_000)
            else:
                rates[key] = v.check_float(key, value, 0.0, 1.0)
        except InputError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return LinkFaults(**rates)


def check_args(args: argparse.Namespace) -> Any:
    """Refusals that depend on more than one option, before any work; returns the
    calibration of --calibration (loaded and validated) or None."""
    for dest, flag in (("stop_node", "--stop-node"), ("reset_node", "--reset-node"),
                       ("sensor_fault", "--sensor-fault")):
        value = getattr(args, dest)
        if value is not None:
            v.check_node(f"{flag} NODE", value[0], args.nodes)
    if args.pty:
        given = [flag for dest, flag in NOT_WITH_PTY.items() if getattr(args, dest)]
        if given:
            raise InputError(f"{' and '.join(given)} cannot go with --pty: the program on the "
                             f"pty drives the beam itself (goals, `calib upload FILE`, ...); "
                             f"--pty takes --nodes, --bus, --seed, --link-faults, "
                             f"--stop-node, --reset-node, --speed and --sensor-fault")
        return None
    if args.nodes > MAX_SHAPE_NODES and not args.ik_only:
        raise InputError(f"--nodes {args.nodes} must be in 1..{MAX_SHAPE_NODES} for a shape "
                         f"change (300 nodes take 3 minutes), or add --ik-only (up to "
                         f"{MAX_NODES:,})")
    given = [f"--{d.replace('_', '-')}" for d in PTY_ONLY if getattr(args, d) is not None]
    if given:
        raise InputError(f"{' and '.join(given)}: only with --pty (they drive the served "
                         f"beam)")
    if args.save_calibration is not None and (args.ik_only or args.calibration is not None):
        raise InputError("--save-calibration saves the calibration this run makes: not with "
                         "--ik-only (none is made) or --calibration (the file is loaded)")
    if args.calibration is not None:
        if args.ik_only:
            raise InputError("--calibration cannot go with --ik-only (no shape change uses it)")
        cal = calib.load(args.calibration)
        if cal.n != args.nodes:
            raise InputError(f"--calibration {args.calibration} has tables for {cal.n} "
                             f"elements but --nodes is {args.nodes}")
        return cal
    return None


def run(args: argparse.Namespace) -> int:
    image_cli.validate(args)
    loaded = check_args(args)
    faults, stop, reset = args.link_faults, args.stop_node, args.reset_node
    if args.pty:
        from ..sim.serve import serve_pty
        serve_pty = image_cli.pty_server(args, serve_pty)

        return serve_pty(args.nodes, seed=args.seed, bus=args.bus,
                         speed=1.0 if args.speed is None else args.speed,
                         sensor_fault=args.sensor_fault, link_faults=faults,
                         stop_node=stop, reset_node=reset)
    goal, what, goal_kappa = _goal(args)
    from ..sim.shape import BeamSim, ShapeOptions, stderr_progress

    options = ShapeOptions() if args.hold_s is None else ShapeOptions(hold_s=args.hold_s)
    wall0 = time.perf_counter()
    BeamSim = image_cli.beam_sim_factory(args, BeamSim)  # noqa: N806 - the engine's BeamSim
    sim = BeamSim(args.nodes, seed=args.seed, bus=args.bus, options=options,
                  progress=stderr_progress,
                  chain_kwargs={"link_faults": faults} if faults else None)
    if args.flash_dir is not None:
        from ..sim import flashdir

        flashdir.load(sim.chain, args.flash_dir)
    if stop:
        sim.chain.stop(stop[0], at_s=stop[1])
    if reset:
        sim.chain.reset(reset[0], at_s=reset[1])
    start_kappa = sim.plant.kappa_per_m.copy()
    out: dict[str, Any] = {"nodes": args.nodes, "bus": args.bus, "seed": args.seed,
                           "goal": what, **image_cli.json_fields(sim)}
    try:
        sim.enumerate()
        if not args.ik_only:
            # the nodes' own tables, loaded at their boot, unless a file is given
            cal = sim.stored_calibration() if loaded is None else None
            out["calibration"] = "stored" if cal is not None else (
                "file" if loaded is not None else "calibrated")
            if cal is None:
                cal = loaded if loaded is not None else sim.calibrate()
                upload = sim.upload(cal)
                if upload["rejected"]:
                    raise RobomatError(f"{upload['rejected']} calibration tables were "
                                       f"rejected by the nodes")
            if args.save_calibration:
                cal.save(args.save_calibration)
        # The physical beam is planar; with --ik-only any goal is solved in 3-D.
        planar = not args.ik_only or goal_kappa_planar(goal)
        ik_result = sim.solve(goal, planar=planar)
        kappa = np.asarray(ik_result.kappa)
        tau = np.asarray(ik_result.tau)
        dp, dw = kin.pose_error(kin.tip_pose(kappa, tau, DEFAULT_LENGTH_M), goal)
        sweeps = max(ik_result.sweeps, 1)
        out["ik"] = {"converged": ik_result.converged, "status": ik_result.status,
                     "position_error_m": dp, "orientation_error_rad": dw,
                     "sweeps": ik_result.sweeps, "sim_time_s": ik_result.sim_time_s,
                     "wall_time_s": ik_result.wall_time_s, "kappa": kappa.tolist()}
        out["messages_per_node"] = float(np.mean(ik_result.messages_per_node))
        out["bytes_per_node"] = float(np.mean(ik_result.bytes_per_node))
        out["messages_per_node_per_sweep"] = out["messages_per_node"] / sweeps
        out["bytes_per_node_per_sweep"] = out["bytes_per_node"] / sweeps
        report = None
        if not args.ik_only and ik_result.converged:
            report = sim.change_shape(goal, ik_result)
            out["physical"] = {"position_error_m": report.position_error_m,
                               "orientation_error_rad": report.orientation_error_rad,
                               "kappa": report.kappa_physical.tolist(),
                               "phases": [vars(p) for p in report.phases]}
        out["faults"] = sim.fault_list()
    except RobomatError as exc:
        out["error"] = str(exc)
        out["faults"] = sim.fault_list()
        report = None
    finally:
        out["heaters_off"] = sim.heaters_off()
        if args.flash_dir is not None:
            from ..sim import flashdir

            flashdir.save(sim.chain, args.flash_dir)
    wall = time.perf_counter() - wall0
    out["sim_time_s"] = sim.chain.now_s
    out["wall_time_s"] = wall
    out["real_time_factor"] = sim.chain.now_s / wall if wall > 0 else math.inf
    out["energy_j"] = float(sim.plant.energy_j)
    out["link"] = sim.chain.link_totals()
    out["injected"] = sim.chain.injected_totals()
    if args.plot is not None:
        plot_run(args.plot, sim, goal, start_kappa, goal_kappa,
                 out.get("ik", {}).get("kappa"), what)
        out["plot"] = str(args.plot)
    ok = ("error" not in out and out.get("ik", {}).get("converged", False)
          and all(p["ok"] for p in out.get("physical", {}).get("phases", [])))
    if args.json:
        print(json.dumps(out, default=float))
    else:
        _print_summary(out)
    if "error" in out:
        print(f"robomat sim: error: {out['error']}", file=sys.stderr)
        return 2
    return 0 if ok else 1


def _print_summary(out: dict[str, Any]) -> None:
    ik = out.get("ik", {})
    print(f"{out['nodes']} nodes on {out['bus']}, {out['goal']}")
    if ik:
        print(f"  IK on the MCUs: {ik['status']} after {ik['sweeps']} sweeps, tip error "
              f"{ik['position_error_m'] * 1e3:.2f} mm / {ik['orientation_error_rad']:.4f} rad; "
              f"{out['messages_per_node_per_sweep']:.1f} messages and "
              f"{out['bytes_per_node_per_sweep']:.0f} bytes per node per sweep")
    phys = out.get("physical")
    if phys:
        print(f"  physical beam: tip error {phys['position_error_m'] * 1e3:.1f} mm / "
              f"{phys['orientation_error_rad']:.3f} rad after "
              f"{len(phys['phases'])} tendon phase(s)")
    print(f"  {out['sim_time_s']:.0f} s simulated in {out['wall_time_s']:.1f} s "
          f"({out['real_time_factor']:.0f}x real time), {out['energy_j']:.0f} J of heat")
    link = out.get("link", {})
    if link.get("retransmits") or link.get("crc_errors"):
        print(f"  links: {link.get('retransmits', 0)} retransmits, "
              f"{link.get('crc_errors', 0)} CRC errors")
    from ..sim.shape import describe_fault

    for fault in out.get("faults", []):
        print(f"  fault: {describe_fault(fault)}")
    print(f"  heaters off at the end: {'yes' if out['heaters_off'] else 'NO'}")
    if "plot" in out:
        print(f"  plot written to {out['plot']}")


def plot_run(path: Path, sim: Any, goal: np.ndarray, start_kappa: np.ndarray,
             goal_kappa: np.ndarray | None, ik_kappa: list[float] | None, what: str) -> None:
    from ..reference.plotting import beam_points

    plt = pyplot()
    fig, (ax, axt) = plt.subplots(1, 2, figsize=(11, 4.8))
    n, length = sim.n, DEFAULT_LENGTH_M
    zeros = np.zeros(n)
    shapes = [("start", start_kappa, "--", "0.6")]
    if goal_kappa is not None:
        shapes.append((f"goal ({what})", goal_kappa, ":", "C3"))
    if ik_kappa is not None:
        shapes.append(("IK on the MCUs", np.asarray(ik_kappa), "-", "C0"))
    shapes.append(("physical beam, final", sim.plant.kappa_per_m, "-", "C2"))
    for label, kappa, style, color in shapes:
        pts = beam_points(np.asarray(kappa), zeros, length)
        ax.plot(pts[:, 0], pts[:, 2], style, color=color, lw=2, label=label)
    ax.plot(goal[0, 3], goal[2, 3], "o", color="C3", ms=7, label="goal tip")
    ax.quiver(goal[0, 3], goal[2, 3], goal[0, 2], goal[2, 2], color="C3", scale=12, width=0.006)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(f"{n}-element beam (x-z plane)", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    if sim.history_t_s:
        t = np.array(sim.history_t_s) / 60.0
        temps = np.array(sim.history_temp_c)
        for i in range(n):
            axt.plot(t, temps[:, i], lw=1, color=plt.cm.viridis(i / max(n - 1, 1)),
                     label=f"element {i}" if n <= 10 else None)
        axt.set_xlabel("simulated time [min]")
        axt.set_ylabel("element temperature [C]")
        axt.set_title("temperatures (plant)", fontsize=10)
        if n <= 10:
            axt.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    try:
        v.savefig(fig, path, dpi=100)
    finally:
        plt.close(fig)
