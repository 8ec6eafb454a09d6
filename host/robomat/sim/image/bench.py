"""The image engine's figures for ``robomat bench sim`` (issue 11, section 6).

* boot: emulated time from power-on to the first byte a chip puts on a wire, and the cycles
  it executed until then;
* IK: configurations a-j and a 3-D goal at n = 10 on both engines: the curvatures and
  twists must be equal bit for bit; cycles executed per sweep per node (one cycle per
  executed half-word: for the M0's 16-bit code that is its instruction count, BL counts
  twice); simulated and wall time, real-time factor;
* heating (the shape change's steady state): n nodes heating towards their setpoint, the
  best of a few slices in CPU time (this machine is shared: wall time says little), with
  the exceptions and Unicorn runs per chip and simulated second;
* shape change (optional, slow): a whole ``robomat sim`` run on the image engine, its real
  -time factor (wall and CPU time) and its physical result against the host engine's.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...errors import RobomatError
from ...reference import configurations
from ...reference import kinematics as kin
from ..chain import Chain, solve
from .chain import ImageChain

LENGTH_M = 0.05
TABLE_POS = [(25.0, 0.5), (40.0, 5.0), (55.0, 12.0)]  # a calibration table: C -> 1/m
GOAL_3D_KAPPA_TAU = ([3.0, -2.0, 4.0, 1.0, -3.0, 2.0, 0.5, -1.0, 2.5, 1.5],
                     [0.2, -0.3, 0.1, 0.0, 0.25, -0.1, 0.3, -0.2, 0.1, 0.0])


def _planar(goal: np.ndarray) -> bool:
    return bool(abs(goal[1, 3]) < 1e-12 and np.allclose(goal[:3, 1], [0.0, 1.0, 0.0]))


def boot() -> dict[str, Any]:
    chain = ImageChain(1, boot=False)
    chain.run_until(lambda: chain.first_frame_us[0] is not None, 1.0, "the first frame")
    mcu = chain.mcus[0]
    return {"first_frame_us": chain.first_frame_us[0], "executed_cycles": mcu.executed_cycles,
            "build_id": f"{chain.build_id:08x}", "native_clock": mcu.clock.native}


def start_heating(chain: ImageChain, settle_s: float = 0.6) -> ImageChain:
    """Every node of ``chain`` heating towards kappa = 5 1/m (one table each), run until
    their heaters are on: the steady state a shape change spends most of its time in."""
    beam = getattr(chain, "beam", None)
    if beam is not None and hasattr(beam, "calib_upload"):  # the host client's requests
        beam.enumerate()
        for i in range(chain.n):
            beam.calib_upload(i, "positive", TABLE_POS)
        beam.set_setpoint(0xFFFF, "kappa", 5.0)
        beam.shape_phase("positive")
    else:
        chain.enumerate()
        for i in range(chain.n):
            chain.upload_calibration(i, 0, TABLE_POS)
        chain.set_setpoint(0xFFFF, "kappa", 5.0)
        chain.set_phase("positive")
    chain.run(settle_s)
    return chain


def heating(n: int = 10, slice_s: float = 3.0, slices: int = 4) -> dict[str, Any]:
    """n heating nodes: the best of ``slices`` runs of ``slice_s`` simulated in CPU time."""
    chain = start_heating(ImageChain(n, length_m=LENGTH_M))
    t0, e0 = chain.now_s, [m.exceptions_taken for m in chain.mcus]
    r0 = [m.runs for m in chain.mcus]
    cpu = []
    for _ in range(slices):
        c = time.process_time()
        chain.run(slice_s)
        cpu.append(time.process_time() - c)
    sim_s = chain.now_s - t0
    return {"n": n, "slice_s": slice_s, "cpu_s": cpu, "best_cpu_s": min(cpu),
            "real_time_factor_cpu": slice_s / min(cpu),
            "exceptions_per_chip_s": float(np.mean(
                [m.exceptions_taken - e for m, e in zip(chain.mcus, e0, strict=True)])) / sim_s,
            "runs_per_chip_s": float(np.mean(
                [m.runs - r for m, r in zip(chain.mcus, r0, strict=True)])) / sim_s,
            "heating": bool(np.all(chain.duties() > 0)),
            "native": chain.mcus[0].native}


def ik_goals(n: int, names: str = "abcdefghij",
             three_d: bool = True) -> list[tuple[str, np.ndarray]]:
    goals = [(c, configurations.get(c).goal(n, LENGTH_M)) for c in names]
    if three_d:
        k, t = (np.resize(np.asarray(v, dtype=float), n) for v in GOAL_3D_KAPPA_TAU)
        goals.append(("3-D", kin.tip_pose(k, t, LENGTH_M)))
    return goals


def ik_equivalence(n: int = 10, names: str = "abcdefghij",
                   three_d: bool = True) -> list[dict[str, Any]]:
    """One solve per goal on each engine, each from a freshly enumerated chain."""
    rows = []
    for name, goal in ik_goals(n, names, three_d):
        planar = _planar(goal)
        host = Chain(n, length_m=LENGTH_M)
        host.beam.enumerate()
        ref = solve(host, goal, planar=planar)
        image = ImageChain(n, length_m=LENGTH_M)
        image.beam.enumerate()
        before = image.executed_cycles()
        wall = time.perf_counter()
        res = solve(image, goal, planar=planar)
        wall = time.perf_counter() - wall
        cycles = image.executed_cycles() - before
        sweeps = max(res.sweeps, 1)
        rows.append({
            "goal": name, "n": n, "planar": planar, "status": res.status,
            "sweeps": res.sweeps, "host_status": ref.status, "host_sweeps": ref.sweeps,
            "equal": bool(np.array_equal(res.kappa, ref.kappa)
                          and np.array_equal(res.tau, ref.tau) and res.sweeps == ref.sweeps),
            "cycles_per_sweep_per_node": float(np.mean(cycles)) / sweeps,
            "cycles_per_sweep_max_node": float(np.max(cycles)) / sweeps,
            "image_sim_time_s": res.sim_time_s, "host_sim_time_s": ref.sim_time_s,
            "wall_time_s": wall, "real_time_factor": res.sim_time_s / wall})
    return rows


def shape_change(n: int, config: str = "g", seed: int = 0,
                 engines: tuple[str, ...] = ("host", "image")) -> dict[str, Any]:
    """A whole shape change on each engine from the same calibration and seed."""
    from .. import calibration as calib
    from ..plant import BeamPlant
    from ..shape import BeamSim
    from .beam import image_beam_sim

    cal = calib.calibrate(BeamPlant(n, seed=seed))
    out: dict[str, Any] = {"n": n, "config": config}
    for engine in engines:
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        sim = image_beam_sim(n, seed=seed) if engine == "image" else BeamSim(n, seed=seed)
        try:
            sim.enumerate()
            sim.upload(cal)
            goal = configurations.get(config).goal(n, LENGTH_M)
            result = sim.solve(goal)
            report = sim.change_shape(goal, result)
        except RobomatError as exc:
            out[engine] = {"error": str(exc), "heaters_off": sim.heaters_off()}
            continue
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        out[engine] = {
            "sim_time_s": sim.chain.now_s, "wall_time_s": wall,
            "real_time_factor": sim.chain.now_s / wall, "cpu_time_s": cpu,
            "real_time_factor_cpu": sim.chain.now_s / cpu,
            "position_error_m": report.position_error_m,
            "orientation_error_rad": report.orientation_error_rad,
            "kappa_physical": report.kappa_physical.tolist(),
            "heaters_off": sim.heaters_off()}
    if "host" in out and "image" in out and "error" not in out["host"] \
            and "error" not in out["image"]:
        out["kappa_physical_max_difference"] = float(np.max(np.abs(
            np.subtract(out["host"]["kappa_physical"], out["image"]["kappa_physical"]))))
    return out
