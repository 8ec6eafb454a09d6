"""``robomat bench sim``: how fast the N-node firmware simulation runs (issue 4, section 6).

* **shape change**: a whole run of ``robomat sim`` (enumerate, upload the calibration, IK on
  the MCUs, both tendon phases, cooling) on a 100-element beam: simulated time, wall time,
  real-time factor (target: >= 20x).
* **IK over the links**: the distributed IK alone on the simulated MCUs for growing n, over
  the UART chain and over the CAN bus: sweeps, simulated and wall-clock time, messages and
  bytes per node per sweep (constant in n), and the wall time per simulated second, which
  says where a transport stops being practical.
* **image engine** (issue 11): the real M0 image on emulated chips
  (``robomat.sim.image.bench``): boot time to the first frame, configurations a-j and a
  3-D goal at n = 10 bit for bit against the host engine, cycles per IK sweep per node,
  real-time factors; with ``--image-shape N`` also a whole shape change on both engines.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from ..errors import RobomatError
from ..reference import configurations
from ..sim.plant import BeamPlant
from ..validate import savefig
from . import common

NAME = "sim"
HELP = "speed of the N-node firmware simulation (shape change, IK over UART and CAN)"

LENGTH_M = 0.05
SIZES = {"uart": (10, 30, 100, 300, 1000), "can": (10, 30, 100, 300)}
QUICK_SIZES = {"uart": (10, 30), "can": (10,)}
#: Whole shape changes (issue 13: >= 1,000x real time at 100 elements, >= 100x at 1,000,
#: in CPU time).
SHAPE_SIZES = (100, 1000)
SHAPE_TARGETS = {100: 1000, 1000: 100}
#: Back-to-back runs of the same shape change on this shared machine differ by up to 1.6x
#: in CPU time (1.8 to 2.9 s at n = 100): the median of a few says more than one run.
SHAPE_REPEATS = 3
REPEAT_MAX_N = 300


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shape-nodes", type=int, default=None,
                        help="beam size of the whole shape change (default 100; quick: 8)")
    parser.add_argument("--config", default="g",
                        help="planar configuration of the shape changes (default g)")
    parser.add_argument("--ik-config", default="c",
                        help="planar configuration of the IK rows (default c, issue 13's)")
    parser.add_argument("--image-shape", type=int, default=0, metavar="N",
                        help="also a whole shape change of N elements on the image engine "
                             "(slow: about 1x real time at N = 5 on this machine)")
    parser.add_argument("--no-image", action="store_true",
                        help="skip the image engine's figures")
    parser.add_argument("--no-loss", action="store_true",
                        help="skip the loss sweep (the whole run over lossy links)")
    parser.add_argument("--shape-repeats", type=common.positive_int, default=SHAPE_REPEATS,
                        help=f"runs of each shape change of up to {REPEAT_MAX_N} elements, "
                             f"timed as the median CPU time (default {SHAPE_REPEATS}; the "
                             "same run, so the same results: only the timing differs)")


def _ik_trial(n: int, bus: str, config: str, seed: int) -> dict[str, Any]:
    from ..sim.shape import BeamSim

    wall0 = time.perf_counter()
    sim = BeamSim(n, seed=seed, bus=bus)
    try:
        sim.enumerate()
        sim.configure_ik()  # set-up: the solve below is timed from its goal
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
    return {"bus": bus, "n": n, "config": config, "status": result.status,
            "sweeps": result.sweeps,
            "ik_sim_time_s": result.sim_time_s, "ik_wall_time_s": result.wall_time_s,
            "total_wall_time_s": time.perf_counter() - wall0,
            "wall_per_sim_s": result.wall_time_s / max(result.sim_time_s, 1e-9),
            "messages_per_node_per_sweep": float(np.mean(result.messages_per_node)) / sweeps,
            "bytes_per_node_per_sweep": float(np.mean(result.bytes_per_node)) / sweeps,
            "can_frames": sim.can_bus.frames if sim.can_bus is not None else None}


def _shape_trial(n: int, config: str, seed: int) -> dict[str, Any]:
    from ..sim import calibration as calib
    from ..sim.shape import BeamSim

    cal = calib.calibrate(BeamPlant(n, seed=seed))   # the lab's job, before the run
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim = BeamSim(n, seed=seed)
    sim.enumerate()
    sim.upload(cal)
    goal = configurations.get(config).goal(n, LENGTH_M)
    result = sim.solve(goal)
    report = sim.change_shape(goal, result)
    wall = time.perf_counter() - wall0
    # CPU time: wall time on this shared 2-core machine says more about the neighbours.
    cpu = time.process_time() - cpu0
    return {"n": n, "config": config, "ik_status": result.status, "sweeps": result.sweeps,
            "sim_time_s": sim.chain.now_s, "wall_time_s": wall,
            "real_time_factor": sim.chain.now_s / wall, "cpu_time_s": cpu,
            "real_time_factor_cpu": sim.chain.now_s / cpu,
            "physical_position_error_m": report.position_error_m,
            "physical_orientation_error_rad": report.orientation_error_rad,
            "energy_j": report.energy_j, "phases_ok": all(p.ok for p in report.phases),
            "heaters_off": sim.heaters_off()}


def _repeated_shape_trial(n: int, config: str, seed: int, repeats: int) -> dict[str, Any]:
    """``_shape_trial`` ``repeats`` times: the first run's results, the median CPU time."""
    runs = [_shape_trial(n, config, seed) for _ in range(repeats)]
    first = runs[0]
    for other in runs[1:]:  # deterministic: a difference is a bug, not noise
        for key in ("sim_time_s", "energy_j", "physical_position_error_m", "sweeps"):
            if other[key] != first[key]:
                raise RuntimeError(f"repeated shape change differs in {key}: {first[key]} "
                                   f"then {other[key]}")
    cpu = [r["cpu_time_s"] for r in runs]
    cpu_s = common.median(cpu)
    wall_s = common.median(r["wall_time_s"] for r in runs)
    out = dict(first)
    out.update(cpu_time_s=cpu_s, cpu_times_s=cpu, wall_time_s=wall_s,
               real_time_factor_cpu=first["sim_time_s"] / cpu_s,
               real_time_factor=first["sim_time_s"] / wall_s, repeats=repeats)
    return out


def run(args: argparse.Namespace) -> int:
    sizes = QUICK_SIZES if args.quick else SIZES
    shape_ns = ((args.shape_nodes,) if args.shape_nodes
                else (8,) if args.quick else SHAPE_SIZES)
    total = sum(len(v) for v in sizes.values()) + len(shape_ns)
    progress = common.Progress(total, "bench sim")
    ik_rows = []
    for bus, ns in sizes.items():
        for n in ns:
            ik_rows.append(_ik_trial(n, bus, args.ik_config, args.seed))
            progress.step(f"IK over {bus}, n = {n}")
    shapes = []
    for n in shape_ns:
        shapes.append(_repeated_shape_trial(n, args.config, args.seed,
                                            1 if args.quick or n > REPEAT_MAX_N
                                            else args.shape_repeats))
        progress.step(f"shape change, n = {n}")
    shape = shapes[0]

    print(f"IK solves: configuration {args.ik_config}, planar, from straight on a configured "
          "beam (IK_CONFIG at set-up); simulated time from the goal to node 0's IK_STATUS")
    print(common.format_table(
        ["bus", "n", "status", "sweeps", "IK sim [s]", "IK wall [s]", "wall/sim",
         "msgs/node/sweep", "bytes/node/sweep"],
        [[r["bus"], r["n"], r["status"][:60], r["sweeps"], f"{r['ik_sim_time_s']:.3f}",
          f"{r['ik_wall_time_s']:.3f}", f"{r['wall_per_sim_s']:.3f}",
          f"{r['messages_per_node_per_sweep']:.2f}", f"{r['bytes_per_node_per_sweep']:.1f}"]
         for r in ik_rows]))
    print()
    for r in shapes:
        target = SHAPE_TARGETS.get(r["n"])
        print(f"shape change of a {r['n']}-element beam (configuration {r['config']}): "
              f"{r['sim_time_s']:.0f} s simulated in {r['cpu_time_s']:.1f} s CPU = "
              f"{r['real_time_factor_cpu']:.0f}x real time"
              + (f" (median of {r['repeats']}: " + ", ".join(f"{c:.1f}" for c in r["cpu_times_s"])
                 + " s)" if r["repeats"] > 1 else "")
              + (f" (target >= {target}x)" if target else "")
              + f" ({r['wall_time_s']:.1f} s wall); physical tip error "
              f"{r['physical_position_error_m'] * 1e3:.1f} mm, "
              f"{r['energy_j']:.0f} J, heaters off: {r['heaters_off']}")
    args.out.mkdir(parents=True, exist_ok=True)
    common.write_json(args.out / "sim.json", {"ik": ik_rows, "shape_change": shape,
                                              "shape_changes": shapes,
                                              "environment": common.environment()})
    _plot(args.out / "sim.png", ik_rows, shapes)
    if not getattr(args, "no_loss", False):
        loss = _loss_sweep(args)
        common.write_json(args.out / "sim_loss.json",
                          {**loss, "environment": common.environment()})
        _plot_loss(args.out / "sim_loss.png", loss)
        print(f"loss sweep results in {args.out}/sim_loss.json and sim_loss.png")
    if not getattr(args, "no_image", False):
        image = _image(args)
        common.write_json(args.out / "sim_image.json",
                          {**image, "environment": common.environment()})
        print(f"image engine results in {args.out}/sim_image.json")
    print(f"results in {args.out}/sim.json and sim.png")
    return 0


LOSS_RATES = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
LOSS_SEEDS = 5
LOSS_NODES = 10


def _loss_sweep(args: argparse.Namespace) -> dict[str, Any]:
    """The whole run (enumeration, upload, IK) at corrupt = drop = p on every link, over
    seeds: success rate (the clean run's curvatures bit for bit), sweeps, simulated time
    (robomat.bench.link_loss; issue 10)."""
    from . import link_loss

    rates = (0.0, 0.1) if args.quick else LOSS_RATES
    seeds = range(2 if args.quick else LOSS_SEEDS)
    plan = [("uart", p) for p in rates] + [("can", p) for p in rates if p in (0.1, 0.2)]
    cal = link_loss.calibration_for(LOSS_NODES)
    clean = link_loss.lossy_run(LOSS_NODES, 0.0, 0, cal, config="c")["kappa"]
    progress = common.Progress(len(plan) * len(seeds), "bench sim: loss sweep")
    rows = []
    for bus, p in plan:
        trials = []
        for seed in seeds:
            trials.append(link_loss.lossy_run(LOSS_NODES, p, seed, cal, bus=bus, config="c"))
            progress.step(f"{bus}, p = {p:g}, seed {seed}")
        good = [t for t in trials if t["status"] == "converged" and t["kappa"] == clean]
        rows.append({"bus": bus, "p": p, "trials": len(trials), "converged": len(good),
                     "success_rate": len(good) / len(trials),
                     "sweeps_median": float(np.median([t["sweeps"] for t in good]))
                     if good else math.nan,
                     "sim_time_s_median": float(np.median([t["sim_time_s"] for t in trials])),
                     "wall_time_s_median": float(np.median([t["wall_time_s"] for t in trials])),
                     "failures": [t["error"] for t in trials if t not in good]})
    print()
    print(f"loss sweep: {LOSS_NODES} nodes, configuration c, enumeration + calibration upload "
          f"+ IK, corrupt = drop = p on every link, {len(seeds)} seeds each")
    print(common.format_table(
        ["bus", "p", "converged (= clean, bit for bit)", "sweeps", "sim [s]", "wall [s]",
         "first failure"],
        [[r["bus"], f"{r['p']:g}", f"{r['converged']}/{r['trials']}",
          f"{r['sweeps_median']:.0f}" if r["converged"] else "-",
          f"{r['sim_time_s_median']:.1f}", f"{r['wall_time_s_median']:.2f}",
          (r["failures"][0][:70] + "...") if r["failures"] else ""] for r in rows]))
    return {"nodes": LOSS_NODES, "config": "c", "clean_kappa": clean, "rows": rows}


def _plot_loss(path: Any, loss: dict[str, Any]) -> None:
    plt = common.pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for bus, marker in (("uart", "o"), ("can", "s")):
        sel = [r for r in loss["rows"] if r["bus"] == bus]
        if not sel:
            continue
        ps = [r["p"] for r in sel]
        a.plot(ps, [100 * r["success_rate"] for r in sel], marker + "-", label=bus)
        b.semilogy(ps, [r["sim_time_s_median"] for r in sel], marker + "-", label=bus)
    a.set_xlabel("corrupt = drop rate p on every link")
    a.set_ylabel("runs converged to the clean curvatures [%]")
    a.set_ylim(-5, 105)
    a.set_title(f"{loss['nodes']} nodes: enumeration, upload, IK", fontsize=10)
    a.legend(fontsize=8)
    b.set_xlabel("corrupt = drop rate p on every link")
    b.set_ylabel("simulated time of the run [s] (median)")
    b.set_title("retransmissions stretch the run", fontsize=10)
    b.legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, path, dpi=100)
    plt.close(fig)


def _image(args: argparse.Namespace) -> dict[str, Any]:
    """The image engine's figures (robomat.sim.image.bench), printed as tables."""
    from ..sim.image import bench as image_bench
    from ..sim.image import ensure_firmware

    ensure_firmware()
    boot = image_bench.boot()
    n = 3 if args.quick else 10
    names = "c" if args.quick else "abcdefghij"
    rows = image_bench.ik_equivalence(n, names, three_d=not args.quick)
    print()
    print(f"image engine (build {boot['build_id']}): first frame {boot['first_frame_us']} us "
          f"after power-on ({boot['executed_cycles']} cycles executed)")
    print(common.format_table(
        ["goal", "n", "status", "sweeps", "= host", "cycles/sweep/node", "max node",
         "IK sim [s]", "host sim [s]", "wall [s]", "x real time"],
        [[r["goal"], r["n"], r["status"], r["sweeps"], "yes" if r["equal"] else "NO",
          f"{r['cycles_per_sweep_per_node']:.0f}", f"{r['cycles_per_sweep_max_node']:.0f}",
          f"{r['image_sim_time_s']:.3f}", f"{r['host_sim_time_s']:.3f}",
          f"{r['wall_time_s']:.2f}", f"{r['real_time_factor']:.2f}"] for r in rows]))
    heat = image_bench.heating(3 if args.quick else 10, slices=2 if args.quick else 4)
    print(f"{heat['n']} heating nodes: {heat['real_time_factor_cpu']:.1f}x real time in CPU "
          f"time (best of {len(heat['cpu_s'])} {heat['slice_s']:.0f} s slices), "
          f"{heat['exceptions_per_chip_s']:.0f} exceptions and {heat['runs_per_chip_s']:.0f} "
          f"emulator runs per chip and second, native wake: {heat['native']}")
    out: dict[str, Any] = {"boot": boot, "ik": rows, "heating": heat,
                           "ik_all_equal": all(r["equal"] for r in rows)}
    if args.image_shape:
        shape = image_bench.shape_change(args.image_shape, args.config, args.seed)
        out["shape_change"] = shape
        for engine in ("host", "image"):
            r = shape.get(engine, {})
            if "error" in r or not r:
                print(f"shape change n = {args.image_shape} on the {engine} engine: "
                      f"{r.get('error', 'not run')}")
                continue
            print(f"shape change n = {args.image_shape} on the {engine} engine: "
                  f"{r['sim_time_s']:.0f} s simulated in {r['wall_time_s']:.0f} s wall = "
                  f"{r['real_time_factor']:.2f}x real time ({r['cpu_time_s']:.0f} s CPU = "
                  f"{r['real_time_factor_cpu']:.2f}x), physical tip error "
                  f"{r['position_error_m'] * 1e3:.2f} mm, heaters off: {r['heaters_off']}")
    return out


def _plot(path: Any, rows: list[dict[str, Any]], shapes: list[dict[str, Any]]) -> None:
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
    speeds = ", ".join(f"{r['real_time_factor_cpu']:.0f}x at n = {r['n']}" for r in shapes)
    b.set_title(f"constant in n; shape change (CPU time):\n{speeds}", fontsize=9)
    b.legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, path, dpi=100)
    plt.close(fig)
