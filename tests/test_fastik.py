"""The compiled centralized IK (robomat.reference.fastik, host/csrc/rm_fastik.c) against the numpy
reference (robomat.reference.kinematics, robomat.reference.ik._solve_centralized): equal to 1e-12 on
drawn beams and goals, with the same iterations, status and error history."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.reference import fastik, ik
from robomat.reference import kinematics as kin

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
    from robomat.reference import configurations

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


def test_the_stall_escape_takes_the_same_path() -> None:
    """d at n = 10 from the straight start: stalls at the wrong-side bend limit, one mirror
    of the bends, converged after 84 iterations in both; without escapes (ik.MAX_ESCAPES
    patched to 0, which the kernel reads at every call) both stop at the same local
    minimum."""
    from robomat.reference import configurations

    n, length = 10, 0.05
    goal = configurations.get("d").goal(n, length)
    opts = ik.IKOptions()
    _assert_same(goal, n, length, opts, np.zeros(n), np.zeros(n))
    fast = _run(goal, n, length, opts, np.zeros(n), np.zeros(n), "c")
    assert (fast[2], fast[3], fast[4], fast[5]) == (True, False, 84, 1)
    escapes = ik.MAX_ESCAPES
    try:
        ik.MAX_ESCAPES = 0
        _assert_same(goal, n, length, opts, np.zeros(n), np.zeros(n))
        stuck = _run(goal, n, length, opts, np.zeros(n), np.zeros(n), "c")
    finally:
        ik.MAX_ESCAPES = escapes
    assert (stuck[2], stuck[3], stuck[4], stuck[5]) == (False, True, 78, 0)


def test_spent_escapes_return_the_best_pose_of_all() -> None:
    """A goal within reach that needs pi of bending (2.5 rad possible): both escapes are
    spent, then a local minimum, and the returned pose is the lowest-cost one of the whole
    run, with the result's errors computed on it. The iteration count is not
    compared: the last stall is a damping overflow after the last ulp-sized improvement on
    a plateau, and the reference itself ends at 122 instead of 125 iterations when the goal
    moves by one ulp."""
    n, length = 5, 0.05
    goal = kin.pose([0.05, 0.0, 0.15])
    goal[:3, :3] = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]
    fast = ik.solve(goal, n, length, method="centralized")
    ref = ik.solve(goal, n, length, method="centralized", backend="numpy")
    assert fast.backend == "c"
    assert (fast.status, fast.escapes) == (ref.status, ref.escapes) == ("local_minimum", 2)
    prob = ik._problem(goal, n, length, ik.IKOptions())
    tip = kin.tip_pose(fast.kappa, fast.tau, length)
    assert math.sqrt(prob.cost(tip)) == pytest.approx(min(fast.history), rel=1e-12)
    dp, dw = kin.pose_error(tip, goal)
    assert fast.position_error_m == pytest.approx(dp, abs=TOL)
    assert fast.orientation_error_rad == pytest.approx(dw, abs=TOL)
    # Both land on the same best pose, to the plateau's spread.
    np.testing.assert_allclose(fast.kappa * length, ref.kappa * length, rtol=0, atol=1e-8)
    assert fast.position_error_m == pytest.approx(ref.position_error_m, abs=1e-9)


def test_out_of_iterations_after_an_escape_returns_the_pose_before_it() -> None:
    """A goal (within reach, not reachable in 400 iterations) where the escape near
    iteration 290 leads to a worse pose than the one it left: both return that earlier,
    better pose (the kernel restores it from its kept copy), the same to 1e-12."""
    n, length = 5, 0.05
    goal = kin.pose([-0.0124, -0.1631, -0.017], [0.0978, -1.3914, 1.6317])
    opts = ik.IKOptions(max_iterations=400)
    start = (np.zeros(n), np.zeros(n))
    spreads = _assert_same(goal, n, length, opts, *start)
    assert max(spreads) <= TOL
    fast = _run(goal, n, length, opts, *start, "c")
    assert (fast[2], fast[3], fast[4], fast[5]) == (False, False, 400, 1)
    best, last = min(fast[6]), fast[6][-1]
    assert best < 0.5 * last  # the run ended far above its best: the kept pose is used
    prob = ik._problem(goal, n, length, opts)
    tip = kin.tip_pose(fast[0], fast[1], length)
    assert math.sqrt(prob.cost(tip)) == pytest.approx(best, rel=1e-12)
    res = ik.solve(goal, n, length, method="centralized", max_iterations=400)
    dp, dw = kin.pose_error(tip, goal)
    assert (res.backend, res.status, res.escapes) == ("c", "max_iterations", 1)
    assert res.position_error_m == pytest.approx(dp, abs=TOL)
    assert res.orientation_error_rad == pytest.approx(dw, abs=TOL)


def test_goal_beyond_reach_takes_no_escape_in_the_kernel() -> None:
    goal = kin.pose([0.2, 0.1, 0.6])  # beyond the 0.5 m beam
    fast = ik.solve(goal, 10, 0.05, method="centralized")
    assert (fast.backend, fast.status, fast.escapes) == ("c", "unreachable", 0)


def test_a_bend_within_the_slack_of_the_limit_is_frozen() -> None:
    """The at-limit rule is the firmware's one-LSB slack (_Problem.limit_slack, about
    3.9e-7 rad at l = 5 cm), not 1e-12 relative: a bend half a slack inside the limit whose
    step pushes outward is frozen (it would have been moved onto the limit before), while
    one as far inside on the other side is free to move back in."""
    n, length = 4, 0.05
    opts = ik.IKOptions(planar=True, max_iterations=1)
    limit = opts.theta_max
    slack = ik._problem(np.eye(4), n, length, opts).limit_slack
    assert slack / 2 > 1e-12 * limit
    theta0 = np.array([limit - slack / 2, limit - slack / 2, 0.0, 0.0])
    goal = kin.tip_pose(np.full(n, limit) / length, np.zeros(n), length)
    prob = ik._problem(goal, n, length, opts)
    ref = ik._solve_centralized(prob, theta0 / length, np.zeros(n), length, 1, 30, False)
    fast = fastik.solve_centralized(prob, theta0 / length, np.zeros(n), length, 1, 30)
    for out in (ref, fast):
        moved = out[0] * length - theta0
        assert out[4] == 1 and out[6][1] < out[6][0]  # the step was taken
        assert abs(moved[1]) < 1e-15  # frozen
        assert moved[0] < -0.05 and abs(moved[2]) > 0.1  # free
    np.testing.assert_allclose(fast[0] * length, ref[0] * length, rtol=0, atol=TOL)
    np.testing.assert_allclose(fast[6], ref[6], rtol=0, atol=TOL)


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
    p.n, p.max_escapes = 3, -1
    assert call(need) == lib.RM_FASTIK_EBADARG
    p.max_escapes = 0
    assert call(need) == lib.RM_FASTIK_OK


def test_unknown_backend_is_named() -> None:
    with pytest.raises(ValueError, match="backend must be one of auto, c, numpy, got 'cuda'"):
        fastik.backend_for("centralized", "cuda")
    assert fastik.backend_for("distributed", "c") == "numpy"
    assert fastik.backend_for("centralized", "numpy") == "numpy"
    assert fastik.backend_for("centralized", "auto") == "c"


# ------------------------------------------------------------- robomat.reference.ik.solve dispatch


def test_solve_runs_the_c_path_by_default_and_says_so() -> None:
    from robomat.reference import configurations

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
