"""``robomat bench sim``: how fast the N-node firmware simulation runs (issue 4, section 6).

* **shape change**: a whole run of ``robomat sim`` (enumerate, upload the calibration, IK on
  the MCUs, both tendon phases, cooling) on a 100-element beam: simulated time, wall time,
  real-time factor (target: >= 20x).
* **IK over the links**: the distributed IK alone on the simulated MCUs for growing n, over
  the UART chain and over the CAN bus: sweeps, simulated and wall-clock time, messages and
  bytes per node per sweep (constant in n), and the wall time per simulated second, which
  says where a transport stops being practical.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from .. import configurations
from ..errors import RobomatError
from ..plant import BeamPlant
from ..validate import savefig
from . import common

NAME = "sim"
HELP = "speed of the N-node firmware simulation (shape change, IK over UART and CAN)"

LENGTH_M = 0.05
SIZES = {"uart": (10, 30, 100, 300, 1000), "can": (10, 30, 100, 300)}
QUICK_SIZES = {"uart": (10, 30), "can": (10,)}


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shape-nodes", type=int, default=None,
                        help="beam size of the whole shape change (default 100; quick: 8)")
    parser.add_argument("--config", default="g", help="planar configuration (default g)")


def _ik_trial(n: int, bus: str, config: str, seed: int) -> dict[str, Any]:
    from ..sim.shape import BeamSim

    wall0 = time.perf_counter()
    sim = BeamSim(n, seed=seed, bus=bus)
    try:
        sim.enumerate()
        goal = configurations.get(config).goal(n, LENGTH_M)
        result = sim.solve(goal)
    except RobomatError as exc:
        # Where a transport stops working is a result of this benchmark, not a crash.
        return {"bus": bus, "n": n, "status": f"failed: {exc}", "sweeps": 0,
                "ik_sim_time_s": sim.chain.now_s, "ik_wall_time_s": math.nan,
                "total_wall_time_s": time.perf_counter() - wall0, "wall_per_sim_s": math.nan,
                "messages_per_node_per_sweep": math.nan, "bytes_per_node_per_sweep": math.nan,
                "can_frames": sim.can_bus.frames if sim.can_bus is not None else None,
                "link": sim.chain.link_totals()}
    sweeps = max(result.sweeps, 1)
    return {"bus": bus, "n": n, "status": result.status, "sweeps": result.sweeps,
            "ik_sim_time_s": result.sim_time_s, "ik_wall_time_s": result.wall_time_s,
            "total_wall_time_s": time.perf_counter() - wall0,
            "wall_per_sim_s": result.wall_time_s / max(result.sim_time_s, 1e-9),
            "messages_per_node_per_sweep": float(np.mean(result.messages_per_node)) / sweeps,
            "bytes_per_node_per_sweep": float(np.mean(result.bytes_per_node)) / sweeps,
            "can_frames": sim.can_bus.frames if sim.can_bus is not None else None}


def _shape_trial(n: int, config: str, seed: int) -> dict[str, Any]:
    from .. import calibration as calib
    from ..sim.shape import BeamSim

    cal = calib.calibrate(BeamPlant(n, seed=seed))   # the lab's job, before the run
    wall0 = time.perf_counter()
    sim = BeamSim(n, seed=seed)
    sim.enumerate()
    sim.upload(cal)
    goal = configurations.get(config).goal(n, LENGTH_M)
    result = sim.solve(goal)
    report = sim.change_shape(goal, result)
    wall = time.perf_counter() - wall0
    return {"n": n, "config": config, "ik_status": result.status, "sweeps": result.sweeps,
            "sim_time_s": sim.chain.now_s, "wall_time_s": wall,
            "real_time_factor": sim.chain.now_s / wall,
            "physical_position_error_m": report.position_error_m,
            "physical_orientation_error_rad": report.orientation_error_rad,
            "energy_j": report.energy_j, "phases_ok": all(p.ok for p in report.phases),
            "heaters_off": sim.heaters_off()}


def run(args: argparse.Namespace) -> int:
    sizes = QUICK_SIZES if args.quick else SIZES
    shape_n = args.shape_nodes or (8 if args.quick else 100)
    total = sum(len(v) for v in sizes.values()) + 1
    progress = common.Progress(total, "bench sim")
    ik_rows = []
    for bus, ns in sizes.items():
        for n in ns:
            ik_rows.append(_ik_trial(n, bus, args.config, args.seed))
            progress.step(f"IK over {bus}, n = {n}")
    shape = _shape_trial(shape_n, args.config, args.seed)
    progress.step(f"shape change, n = {shape_n}")

    print(common.format_table(
        ["bus", "n", "status", "sweeps", "IK sim [s]", "IK wall [s]", "wall/sim",
         "msgs/node/sweep", "bytes/node/sweep"],
        [[r["bus"], r["n"], r["status"][:60], r["sweeps"], f"{r['ik_sim_time_s']:.3f}",
          f"{r['ik_wall_time_s']:.3f}", f"{r['wall_per_sim_s']:.3f}",
          f"{r['messages_per_node_per_sweep']:.2f}", f"{r['bytes_per_node_per_sweep']:.1f}"]
         for r in ik_rows]))
    print()
    print(f"shape change of a {shape['n']}-element beam (configuration {shape['config']}): "
          f"{shape['sim_time_s']:.0f} s simulated in {shape['wall_time_s']:.1f} s wall = "
          f"{shape['real_time_factor']:.0f}x real time (target >= 20x); physical tip error "
          f"{shape['physical_position_error_m'] * 1e3:.1f} mm, "
          f"{shape['energy_j']:.0f} J, heaters off: {shape['heaters_off']}")
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_json(args.out / "sim.json", {"ik": ik_rows, "shape_change": shape,
                                              "environment": common.environment()})
    _plot(args.out / "sim.png", ik_rows, shape)
    print(f"results in {args.out}/sim.json and sim.png")
    return 0


def _plot(path: Any, rows: list[dict[str, Any]], shape: dict[str, Any]) -> None:
    plt = common.pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for bus, marker in (("uart", "o"), ("can", "s")):
        sel = [r for r in rows if r["bus"] == bus and r["status"] == "converged"]
        if not sel:
            continue
        ns = [r["n"] for r in sel]
        a.loglog(ns, [r["ik_wall_time_s"] for r in sel], marker + "-", label=f"{bus}: wall")
        a.loglog(ns, [r["ik_sim_time_s"] for r in sel], marker + "--", label=f"{bus}: simulated")
        b.semilogx(ns, [r["messages_per_node_per_sweep"] for r in sel], marker + "-",
                   label=bus)
    a.set_xlabel("nodes n")
    a.set_ylabel("IK time [s]")
    a.set_title("distributed IK on the simulated MCUs", fontsize=10)
    a.legend(fontsize=8)
    b.set_xlabel("nodes n")
    b.set_ylabel("IK frames per node per sweep")
    b.set_ylim(bottom=0)
    b.set_title(f"constant in n; shape change of {shape['n']} elements: "
                f"{shape['real_time_factor']:.0f}x real time", fontsize=9)
    b.legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, path, dpi=100)
    plt.close(fig)
