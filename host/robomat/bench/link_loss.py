"""The loss sweep of ``robomat bench sim`` (issue 10): the whole run over lossy links.

One trial is what a user's run does before the beam moves: enumerate (confirmed by a
second pass), upload every calibration table, solve the IK on the MCUs, with every link
(UART chain or CAN bus) corrupting and dropping frames at the same rate ``p`` each. It
succeeds when the IK converges to the curvatures of the fault-free run, bit for bit (the
link layer delivers every payload exactly once and in order, so any difference is a bug);
a run the links cannot carry ends with the one line of :class:`~robomat.sim.shape.BeamSim`
that names what was awaited and the links' loss and retransmission counters.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import RobomatError
from ..hardware import calibration as calib
from ..reference import configurations
from ..sim import calibration as sim_calib
from ..sim.links import LinkFaults
from ..sim.plant import BeamPlant

LENGTH_M = 0.05


def calibration_for(n: int, seed: int = 0) -> calib.Calibration:
    """The lab's calibration of the beam built with ``seed`` (made once per beam)."""
    return sim_calib.calibrate(BeamPlant(n, seed=seed))


def lossy_run(n: int, p: float, seed: int, cal: calib.Calibration, bus: str = "uart",
              config: str = "c") -> dict[str, Any]:
    """One trial at corrupt = drop = ``p`` on every link (see the module docstring)."""
    from ..sim.shape import BeamSim

    faults = LinkFaults(corrupt=p, drop=p) if p > 0 else None
    wall0 = time.perf_counter()
    sim = BeamSim(n, seed=seed, bus=bus,
                  chain_kwargs={"link_faults": faults} if faults else None)
    out: dict[str, Any] = {"n": n, "p": p, "seed": seed, "bus": bus, "config": config}
    try:
        sim.enumerate()
        sim.upload(cal)
        result = sim.solve(configurations.get(config).goal(n, LENGTH_M))
        out.update(status=result.status, sweeps=result.sweeps,
                   kappa=np.asarray(result.kappa).tolist(), error="")
    except RobomatError as exc:
        out.update(status="failed", sweeps=0, kappa=None, error=str(exc))
    out.update(sim_time_s=sim.chain.now_s, wall_time_s=time.perf_counter() - wall0,
               link=sim.chain.link_totals(), injected=sim.chain.injected_totals(),
               upload_retries=getattr(sim, "upload_retries", 0),
               dropped=int(sum(s["dropped"] for s in sim.chain.node_stats())))
    return out
