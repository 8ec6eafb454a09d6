"""The compiled centralized IK (robomat.fastik, host/csrc/rm_fastik.c) against the numpy
reference (robomat.kinematics, robomat.ik._solve_centralized): equal to 1e-12 on drawn beams
and goals, with the same iterations, status and error history."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat import fastik, ik
from robomat import kinematics as kin

#: Agreement demanded of every number (positions in m, angles in rad, Jacobian entries).
TOL = 1e-12

lengths_m = st.floats(0.01, 0.2)
angles = st.floats(-math.pi, math.pi)


@st.composite
def beams(draw: st.DrawFn, max_n: int = 64) -> tuple[np.ndarray, np.ndarray, float]:
    """(kappa [1/m], tau [rad], l [m]): bends up to pi per element, some exactly straight
    and some below the Jacobian's series threshold |theta| < 0.05."""
    n = draw(st.integers(1, max_n))
    length = draw(lengths_m)
    bend = st.one_of(st.just(0.0), st.floats(-0.05, 0.05), angles)
    theta = np.array(draw(st.lists(bend, min_size=n, max_size=n)))
    tau = np.array(draw(st.lists(angles, min_size=n, max_size=n)))
    return theta / length, tau, length


@settings(max_examples=examples(60))
@given(beams())
def test_frames_tip_and_jacobian_equal_the_reference(beam) -> None:  # noqa: ANN001
    kappa, tau, length = beam
    np.testing.assert_allclose(fastik.frames(kappa, tau, length),
                               kin.frames(kappa, tau, length), rtol=0, atol=TOL)
    np.testing.assert_allclose(fastik.tip_pose(kappa, tau, length),
                               kin.tip_pose(kappa, tau, length), rtol=0, atol=TOL)
    np.testing.assert_allclose(fastik.jacobian(kappa, tau, length),
                               kin.jacobian(kappa, tau, length), rtol=0, atol=TOL)


def test_straight_beam_tip_and_a_quarter_circle() -> None:
    tip = fastik.tip_pose(np.zeros(4), np.zeros(4), 0.05)
    np.testing.assert_allclose(tip[:3, 3], [0.0, 0.0, 0.2], atol=1e-15)
    # Four elements of 0.05 m bent pi/8 each: a quarter circle of radius 0.2 / (pi / 2).
    radius = 0.2 / (math.pi / 2)
    tip = fastik.tip_pose(np.full(4, 1 / radius), np.zeros(4), 0.05)
    np.testing.assert_allclose(tip[:3, 3], [radius, 0.0, radius], atol=1e-14)
    np.testing.assert_allclose(tip[:3, 2], [1.0, 0.0, 0.0], atol=1e-14)


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, int, float, ik.IKOptions, np.ndarray,
                                      np.ndarray]:
    """A goal (the tip of a drawn configuration within the bend limit, sometimes moved off
    it, sometimes out of reach), n, l, options (3-D, planar, position-only) and a start."""
    n = draw(st.integers(1, 64))
    length = draw(lengths_m)
    mode = draw(st.sampled_from(["full", "position_only", "planar", "planar_position"]))
    planar = mode.startswith("planar")
    position_only = mode in ("position_only", "planar_position")
    theta_max = 0.5
    within = st.floats(-theta_max, theta_max)
    theta = np.array(draw(st.lists(within, min_size=n, max_size=n)))
    tau = np.zeros(n) if planar else np.array(draw(st.lists(angles, min_size=n, max_size=n)))
    goal = kin.tip_pose(theta / length, tau, length)
    shift = draw(st.sampled_from([0.0, 0.0, 0.1, 1.5]))  # of the beam length n * l
    if shift:
        direction = np.array([1.0, 0.0, 0.3]) if planar else np.array([0.3, -0.5, 0.8])
        goal[:3, 3] += shift * n * length * direction / np.linalg.norm(direction)
    if draw(st.booleans()):
        k0 = np.zeros(n)
        t0 = np.zeros(n)
    else:
        k0 = np.array(draw(st.lists(within, min_size=n, max_size=n))) / length
        t0 = np.zeros(n) if planar else np.array(draw(st.lists(angles, min_size=n,
                                                               max_size=n)))
    opts = ik.IKOptions(planar=planar, position_only=position_only, theta_max=theta_max,
                        max_iterations=draw(st.sampled_from([1, 40, 1000])))
    return goal, n, length, opts, k0, t0


def _run(goal: np.ndarray, n: int, length: float, opts: ik.IKOptions, k0: np.ndarray,
         t0: np.ndarray, backend: str) -> tuple:  # type: ignore[type-arg]
    g, n, length, _, k, t = ik._validate(goal, n, length, 1, k0, t0, opts)
    prob = ik._problem(g, n, length, opts)
    max_it = opts.max_iterations if opts.max_iterations is not None else 1000
    if backend == "c":
        return fastik.solve_centralized(prob, k, t, length, max_it, 30)
    return ik._solve_centralized(prob, k, t, length, max_it, 30, generic=False)


def _assert_same(goal: np.ndarray, n: int, length: float, opts: ik.IKOptions,
                 k0: np.ndarray, t0: np.ndarray) -> tuple[float, ...]:
    """C and numpy agree: iterations, convergence and stall flag exactly; bend angles,
    twists and the error history to 1e-12, or, where the reference itself does not repeat
    to 1e-12, to 10x its own spread: the reference run again on the goal moved by one ulp
    (long runs at small damping amplify rounding along the beam's self-motion). Returns the
    reference's spreads (bend, twist, history)."""
    ref = _run(goal, n, length, opts, k0, t0, "numpy")
    fast = _run(goal, n, length, opts, k0, t0, "c")
    nudged = goal.copy()
    nudged[:3, 3] *= 1.0 + 2.0 ** -52
    ulp = _run(nudged, n, length, opts, k0, t0, "numpy")
    k_ref, t_ref, conv_ref, stall_ref, it_ref, esc_ref, hist_ref = ref
    k_fast, t_fast, conv_fast, stall_fast, it_fast, esc_fast, hist_fast = fast
    assert (it_fast, conv_fast, stall_fast, esc_fast) == (it_ref, conv_ref, stall_ref, esc_ref)

    def circle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.angle(np.exp(1j * (a - b)))  # twists are wrapped to [-pi, pi)

    spreads = (float(np.max(np.abs(ulp[0] - k_ref))) * length,
               float(np.max(np.abs(circle(ulp[1], t_ref)))),
               float(np.max(np.abs(np.subtract(ulp[6][:len(hist_ref)],
                                               hist_ref[:len(ulp[6])])))))
    tol = [max(TOL, 10.0 * s) for s in spreads]
    np.testing.assert_allclose(k_fast * length, k_ref * length, rtol=0, atol=tol[0])
    np.testing.assert_allclose(circle(t_fast, t_ref), 0.0, rtol=0, atol=tol[1])
    np.testing.assert_allclose(hist_fast, hist_ref, rtol=0, atol=tol[2])
    return spreads


@settings(max_examples=examples(40))
@given(problems())
def test_solve_equals_the_reference(problem) -> None:  # noqa: ANN001
    _assert_same(*problem)


@pytest.mark.parametrize("config", ["d", "e", "g"])
def test_bend_limit_configurations_take_the_same_path(config: str) -> None:
    """d and e put every element at the bend limit: the active set frees elements pass after
    pass for 170-250 iterations at damping 1e-4, and the twists drift along the beam's
    self-motion, where the reference itself does not repeat to 1e-12 (see _assert_same).
    g is an ordinary goal (9 iterations): 1e-12 holds outright."""
    from robomat import configurations

    n, length = 10, 0.05
    goal = configurations.get(config).goal(n, length)
    rng = np.random.default_rng(7)
    k0 = rng.uniform(-0.5, 0.5, n) / length
    t0 = rng.uniform(-math.pi, math.pi, n)
    spreads = _assert_same(goal, n, length, ik.IKOptions(), k0, t0)
    res = fastik.solve_centralized(ik._problem(goal, n, length, ik.IKOptions()),
                                   k0, t0, length, 1000, 30)
    assert res[2] and res[4] > 5
    if config == "g":
        assert max(spreads) <= TOL


def test_kernel_rejects_bad_arguments_and_a_short_workspace() -> None:
    mod = fastik.load()
    ffi, lib = mod.ffi, mod.lib
    p = ffi.new("rm_fastik_problem_t *")
    p.n, p.length_m, p.max_iterations, p.stall_iterations = 3, 0.05, 10, 5
    k = np.zeros(3)
    t = np.zeros(3)
    out = np.zeros(3)
    hist = np.zeros(11)
    res = ffi.new("rm_fastik_result_t *")
    need = lib.rm_fastik_work_doubles(3)
    work = np.zeros(need)

    def call(size: int) -> int:
        return lib.rm_fastik_solve(p, ffi.from_buffer("double[]", k),
                                   ffi.from_buffer("double[]", t),
                                   ffi.from_buffer("double[]", out),
                                   ffi.from_buffer("double[]", hist),
                                   ffi.from_buffer("double[]", work), size, res)

    assert call(need - 1) == lib.RM_FASTIK_EWORK
    p.length_m = 0.0
    assert call(need) == lib.RM_FASTIK_EBADARG
    p.length_m, p.n = 0.05, 0
    assert call(need) == lib.RM_FASTIK_EBADARG


def test_unknown_backend_is_named() -> None:
    with pytest.raises(ValueError, match="backend must be one of auto, c, numpy, got 'cuda'"):
        fastik.backend_for("centralized", "cuda")
    assert fastik.backend_for("distributed", "c") == "numpy"
    assert fastik.backend_for("centralized", "numpy") == "numpy"
    assert fastik.backend_for("centralized", "auto") == "c"


# ------------------------------------------------------------- robomat.ik.solve dispatch


def test_solve_runs_the_c_path_by_default_and_says_so() -> None:
    from robomat import configurations

    n, length = 12, 0.05
    goal = configurations.get("g").goal(n, length)
    fast = ik.solve(goal, n, length, method="centralized")
    ref = ik.solve(goal, n, length, method="centralized", backend="numpy")
    assert (fast.backend, ref.backend) == ("c", "numpy")
    assert fast.to_dict()["backend"] == "c"
    assert (fast.status, fast.iterations) == (ref.status, ref.iterations) == ("converged",
                                                                              ref.iterations)
    np.testing.assert_allclose(fast.kappa * length, ref.kappa * length, rtol=0, atol=TOL)
    np.testing.assert_allclose(fast.tau, ref.tau, rtol=0, atol=TOL)
    assert fast.position_error_m == pytest.approx(ref.position_error_m, abs=TOL)
    assert ik.solve(goal, n, length, method="centralized", backend="c").backend == "c"
    # Only the centralized method has a compiled path.
    assert ik.solve(goal, n, length, method="distributed").backend == "numpy"


def test_solve_names_an_unknown_backend() -> None:
    with pytest.raises(ValueError, match="backend must be one of auto, c, numpy"):
        ik.solve(np.eye(4), 3, 0.05, method="centralized", backend="gpu")


@pytest.mark.parametrize(("goal_xyz", "planar", "position_only", "max_iterations"), [
    ((0.1, 0.05, 0.4), False, True, None),       # reachable, position only
    ((0.0, 0.0, 0.9), False, False, None),       # beyond reach: unreachable
    ((0.1, 0.1, 0.4), True, True, None),         # off the plane of a planar beam
    (None, True, False, None),                   # planar, full pose, reachable
    ((0.3, 0.1, 0.2), False, False, 2),          # out of iterations
])
def test_solve_statuses_and_errors_match_the_reference(goal_xyz: tuple[float, ...] | None,
                                                       planar: bool, position_only: bool,
                                                       max_iterations: int | None) -> None:
    """(Not a local minimum: where LM stalls on a plateau, the stall count is not even
    reproducible by the reference itself; one ulp on the goal changes it from 30 to 29.)"""
    n, length = 10, 0.05
    if goal_xyz is None:
        goal = kin.tip_pose(np.linspace(-0.2, 0.45, n) / length, np.zeros(n), length)
    else:
        goal = kin.pose(goal_xyz, [0.0, 0.3, 0.0])
    kw = {"planar": planar, "position_only": position_only}
    if max_iterations is not None:
        kw["max_iterations"] = max_iterations
    fast = ik.solve(goal, n, length, method="centralized", **kw)
    ref = ik.solve(goal, n, length, method="centralized", backend="numpy", **kw)
    assert fast.backend == "c"
    assert (fast.status, fast.converged, fast.iterations) == (ref.status, ref.converged,
                                                              ref.iterations)
    assert fast.position_error_m == pytest.approx(ref.position_error_m, abs=TOL)
    assert fast.orientation_error_rad == pytest.approx(ref.orientation_error_rad, abs=TOL)
    np.testing.assert_allclose(fast.history, ref.history, rtol=0, atol=TOL)


def test_solve_rejects_what_the_reference_rejects() -> None:
    for kwargs, message in (({"n": 2}, "window must be in 1..n"),
                            ({"n": 4, "theta_max": 4.0}, "theta_max must be in"),
                            ({"n": 4, "bogus": 1}, "unknown IK option")):
        for backend in ("c", "numpy"):
            with pytest.raises(ValueError, match=message):
                ik.solve(np.eye(4), length=0.05, method="centralized", backend=backend,
                         **kwargs)
