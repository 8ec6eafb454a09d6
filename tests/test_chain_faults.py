"""A node that stops or restarts, at any step of a run, ends it with one line naming the
node and who noticed it (issue 10, requirement 3): the first, a middle and the last node
of a 5-node beam, in enumeration, the calibration upload, the IK, heating and the hold.

Each drill goes through :class:`robomat.sim.shape.BeamSim`'s ``on_step`` hook: the node
stops (or resets) 50 ms into the step, so every step is hit whatever its length."""

from __future__ import annotations

import numpy as np
import pytest

from robomat.hardware import calibration as calib
from robomat.reference import configurations
from robomat.sim import calibration as sim_calib
from robomat.sim.plant import BeamPlant
from robomat.sim.shape import BeamSim, RunFailure, ShapeOptions

N = 5
LENGTH_M = 0.05
STEPS = ("enumeration", "the calibration upload", "the IK", "heating (positive)",
         "the hold (positive)")
FIRST, MIDDLE, LAST = 0, 2, N - 1


@pytest.fixture(scope="module")
def cal() -> calib.Calibration:
    return sim_calib.calibrate(BeamPlant(N, seed=0))


def drill(cal: calib.Calibration, kind: str, node: int, step: str) -> tuple[BeamSim, str]:
    """Run enumeration, upload, IK and the shape change with the drill; the failure line."""
    sim: BeamSim

    def on_step(name: str) -> None:
        if name == step:
            getattr(sim.chain, kind)(node, at_s=sim.chain.now_s + 0.02)

    sim = BeamSim(N, seed=0, options=ShapeOptions(hold_s=60.0), on_step=on_step)
    goal = configurations.get("a").goal(N, LENGTH_M)  # planar, bends one way: one phase
    with pytest.raises(RunFailure) as failure:
        sim.enumerate()
        sim.upload(cal)
        result = sim.solve(goal)
        sim.change_shape(goal, result)
    return sim, str(failure.value)


def noticed_by(node: int) -> str:
    # Node 0's neighbour toward the base is the host. A middle node's tip-side neighbour
    # reports it too, but that report would have to cross the dead node itself.
    return "the host" if node == FIRST else f"node {node - 1}"


@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize("node", [FIRST, MIDDLE, LAST])
def test_a_node_that_stops_is_named_with_who_noticed_and_when(
        cal: calib.Calibration, node: int, step: str) -> None:
    sim, line = drill(cal, "stop", node, step)
    assert line == f"node {node} stopped answering (noticed by {noticed_by(node)} during {step})"
    assert sim.heaters_off()


@pytest.mark.parametrize(("node", "step"), [(FIRST, "the IK"), (MIDDLE, "enumeration"),
                                            (MIDDLE, "heating (positive)"),
                                            (LAST, "the calibration upload"),
                                            (LAST, "the hold (positive)")])
def test_a_node_that_resets_is_named_with_who_noticed_and_when(
        cal: calib.Calibration, node: int, step: str) -> None:
    sim, line = drill(cal, "reset", node, step)
    assert line.startswith(f"node {node} reset (noticed by ")
    assert line.endswith(f" during {step})")
    assert sim.heaters_off()
    assert np.all(sim.chain.duties() == 0.0)
