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

from .. import calibration as calib
from .. import configurations
from .. import kinematics as kin
from ..errors import InputError, RobomatError
from ..plotting import pyplot
from ..sim.image import cli as image_cli

DEFAULT_LENGTH_M = 0.05


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run N copies of the firmware on a simulated beam",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nodes", "-n", type=int, default=10, help="number of elements (default 10)")
    goal = p.add_mutually_exclusive_group()
    goal.add_argument("--config", help="configuration a..j whose tip pose is the goal "
                                       "(planar ones: a, b, d, g; default g)")
    goal.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "Z"),
                      help="goal tip position [m] (in the x-z plane: Y = 0)")
    p.add_argument("--rotvec", nargs=3, type=float, metavar=("RX", "RY", "RZ"),
                   help="goal orientation as a rotation vector [rad] (about y only)")
    p.add_argument("--bus", choices=("uart", "can"), default="uart",
                   help="link between the nodes: UART chain (default) or one CAN bus")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the beam's manufacturing, ADC noise and link faults")
    p.add_argument("--calibration", type=Path,
                   help="load calibration tables from this file instead of calibrating")
    p.add_argument("--save-calibration", type=Path,
                   help="save the calibration made for this run to this file")
    p.add_argument("--ik-only", action="store_true",
                   help="stop after the IK (no physical shape change)")
    p.add_argument("--hold-s", type=float, default=None,
                   help="how long elements stay at their setpoint before cooling [s]")
    p.add_argument("--link-faults", default="",
                   help="fault rates on every link, e.g. corrupt=0.01,drop=0.01,duplicate=0")
    p.add_argument("--stop-node", metavar="I@T",
                   help="node I stops answering at simulated time T [s] (fault drill)")
    p.add_argument("--reset-node", metavar="I@T",
                   help="node I resets at simulated time T [s] (fault drill)")
    p.add_argument("--pty", action="store_true",
                   help="serve the simulated base node on a pseudo-terminal instead")
    p.add_argument("--sensor-fault", metavar="I@T1:T2",
                   help="with --pty: node I's thermistor is open from T1 to T2 simulated "
                        "seconds (a fault drill for the console)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="with --pty: simulated seconds per wall second (default 1)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    image_cli.add_arguments(p)
    p.add_argument("--plot", type=Path,
                   help="write start, goal and final shapes and the temperatures here")
    p.set_defaults(func=run)


def _goal(args: argparse.Namespace) -> tuple[np.ndarray, str, np.ndarray | None]:
    """(goal pose, description, the configuration's own curvatures if any)."""
    if args.nodes < 1:
        raise InputError(f"--nodes must be >= 1, got {args.nodes}")
    if args.goal is None:
        name = args.config or "g"
        if args.rotvec is not None:
            raise InputError("--rotvec goes with --goal, not with --config")
        cfg = configurations.get(name)
        kappa, tau = cfg.profile(args.nodes, DEFAULT_LENGTH_M)
        if np.any(tau != 0.0) and not args.ik_only:
            planar = [c for c, v in configurations.load().items()
                      if not np.any(v.profile(4, DEFAULT_LENGTH_M)[1])]
            raise InputError(f"configuration {name} has twist, but the simulated tabletop "
                             f"beam is planar (its twist is fixed at 0 by the build): "
                             f"choose one of {', '.join(planar)}, or add --ik-only to "
                             f"solve it in 3-D on the MCUs without the shape change")
        return cfg.goal(args.nodes, DEFAULT_LENGTH_M), f"configuration {name}", kappa
    values = list(args.goal) + list(args.rotvec or [])
    if not np.all(np.isfinite(values)):
        raise InputError(f"goal values must be finite numbers, got {values}")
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


def _node_at(text: str | None, flag: str, n: int) -> tuple[int, float] | None:
    if not text:
        return None
    try:
        node, at = text.split("@")
        i, t = int(node), float(at)
    except ValueError:
        raise InputError(f"{flag} {text!r}: expected NODE@SECONDS, e.g. 3@1.0") from None
    if not 0 <= i < n or not t >= 0:
        raise InputError(f"{flag} {text!r}: node must be in 0..{n - 1} and time >= 0")
    return i, t


def _sensor_fault(text: str | None, n: int) -> tuple[int, float, float] | None:
    if not text:
        return None
    try:
        node, window = text.split("@")
        start, end = window.split(":")
        out = (int(node), float(start), float(end))
    except ValueError:
        raise InputError(f"--sensor-fault {text!r}: expected NODE@FROM:TO, e.g. 2@0:30") \
            from None
    if not 0 <= out[0] < n or not 0 <= out[1] < out[2]:
        raise InputError(f"--sensor-fault {text!r}: node must be in 0..{n - 1} and "
                         f"0 <= FROM < TO")
    return out


def _faults(text: str) -> Any:
    if not text:
        return None
    from ..sim.links import LinkFaults

    rates: dict[str, Any] = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        if key not in LinkFaults.__dataclass_fields__:
            raise InputError(f"--link-faults: unknown fault {key!r}: choose from "
                             f"{', '.join(LinkFaults.__dataclass_fields__)}")
        try:
            rates[key] = int(value) if key == "delay_us" else float(value)
        except ValueError:
            raise InputError(f"--link-faults: {part!r} is not NAME=NUMBER") from None
    return LinkFaults(**rates)


def run(args: argparse.Namespace) -> int:
    image_cli.validate(args)
    goal, what, goal_kappa = _goal(args)
    faults = _faults(args.link_faults)
    stop = _node_at(args.stop_node, "--stop-node", args.nodes)
    reset = _node_at(args.reset_node, "--reset-node", args.nodes)
    if args.pty:
        from ..sim.serve import serve_pty
        serve_pty = image_cli.pty_server(args, serve_pty)

        return serve_pty(args.nodes, seed=args.seed, bus=args.bus, speed=args.speed,
                         calibration=args.calibration,
                         sensor_fault=_sensor_fault(args.sensor_fault, args.nodes))
    from ..sim.shape import BeamSim, ShapeOptions, stderr_progress

    options = ShapeOptions() if args.hold_s is None else ShapeOptions(hold_s=args.hold_s)
    wall0 = time.perf_counter()
    BeamSim = image_cli.beam_sim_factory(args, BeamSim)  # noqa: N806 - the engine's BeamSim
    sim = BeamSim(args.nodes, seed=args.seed, bus=args.bus, options=options,
                  progress=stderr_progress,
                  chain_kwargs={"link_faults": faults} if faults else None)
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
            cal = calib.load(args.calibration) if args.calibration else sim.calibrate()
            if args.save_calibration:
                cal.save(args.save_calibration)
            upload = sim.upload(cal)
            if upload["rejected"]:
                raise RobomatError(f"{upload['rejected']} calibration tables were rejected "
                                   f"by the nodes")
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
    from ..plotting import beam_points

    plt = pyplot()
    path.parent.mkdir(parents=True, exist_ok=True)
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
    fig.savefig(path, dpi=100)
    plt.close(fig)
