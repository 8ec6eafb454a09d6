"""Hypothesis properties of the fixed-point IK (rm_ik) against the float reference
(robomat.reference.ik), issue 14: one LM step of one window solve and one whole sweep, on drawn
beams (n 3..64, bends up to the bend limit and exactly at it, near kappa = 0, twists over
the full circle and at the wrap-around, element lengths 5 mm .. 0.5 m), drawn goals (near,
far, unreachable), every window size, 3-D, planar and position-only.

The bounds are derived in docs/fixed_point.md ("How far the fixed-point step may be from
the float step"); tests/ikprops.py computes them for each example. Both sides start from
the C's inputs (Q16.16 values, the wire poses, the Q2.30 length), so what is compared is
the C's arithmetic, not the wire's rounding of a float beam.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import ikprops as P
import numpy as np
import pytest
from conftest import examples
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from robomat import _native
from robomat.firmware import kinematics as fk
from robomat.reference import ik
from robomat.reference import kinematics as kin

THETA_MAX = 0.5
# Damping values a default window solve steps through (0.05 halved on success, quadrupled
# on failure, DAMPING_MIN .. WINDOW_DAMPING_MAX) and any value between.
DAMPINGS = st.one_of(st.sampled_from([0.05, 0.025, 0.0125, 0.00625, 0.2, 0.8, 3.2, 12.8]),
                     st.floats(1e-3, 1.0))
# Bends as fractions of the bend limit: anywhere, at it, a hair inside, at and near zero.
BENDS = st.one_of(st.floats(-1.0, 1.0), st.sampled_from(
    [1.0, -1.0, 1.0 - 1e-7, -(1.0 - 1e-7), 0.0, 1e-7, -1e-7, 1e-4]))
# Twists over the full circle, at the wrap-around and next to it.
TWISTS = st.one_of(st.floats(-math.pi, math.pi), st.sampled_from(
    [math.pi, -math.pi, math.pi - 1e-5, -math.pi + 1e-5, 0.0, 1e-6]))
LENGTHS = st.one_of(st.sampled_from([0.005, 0.05, 0.2, 0.5]), st.floats(0.005, 0.5))


@st.composite
def beams(draw: st.DrawFn, max_n: int = 64) -> P.Beam:
    n = draw(st.integers(3, max_n))
    window = draw(st.integers(1, 3))
    length = draw(LENGTHS)
    length_q30 = int(round(length * P.Q30))
    length = length_q30 / P.Q30
    planar = draw(st.booleans())
    position_only = draw(st.booleans())
    bends = draw(st.lists(BENDS, min_size=n, max_size=n))
    twists = [0.0] * n if planar else draw(st.lists(TWISTS, min_size=n, max_size=n))
    kappa_q16 = [int(round(b * THETA_MAX / length * P.Q16)) for b in bends]
    tau_q16 = [int(round(t * P.Q16)) for t in twists]
    kind = draw(st.sampled_from(["near", "far", "unreachable"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kappa, tau = np.array(kappa_q16) / P.Q16, np.array(tau_q16) / P.Q16
    if kind == "near":  # a few hundredths of a radian away
        kappa = np.clip(kappa + rng.normal(0.0, 0.02, n) / length, -THETA_MAX / length,
                        THETA_MAX / length)
        goal = kin.tip_pose(kappa, tau if planar else tau + rng.normal(0.0, 0.02, n), length)
    elif kind == "far":  # another beam's tip
        goal = kin.tip_pose(rng.uniform(-1, 1, n) * THETA_MAX / length,
                            np.zeros(n) if planar else rng.uniform(-math.pi, math.pi, n),
                            length)
    else:  # 1.2 .. 3 beam lengths away, any orientation
        direction = rng.normal(size=3)
        goal = kin.pose(direction / np.linalg.norm(direction) * n * length
                        * rng.uniform(1.2, 3.0), rng.normal(size=3))
    node = draw(st.integers(0, n - min(window, n)))
    return P.Beam(n, length_q30, kappa_q16, tau_q16, goal, planar, position_only, window, node)


def _wrapped(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _window_setup(beam: P.Beam, damping: float
                  ) -> tuple[P.WindowCase, ik.IKOptions, P.StepBound]:
    beam.window = min(beam.window, beam.n)
    case = P.window_case(beam, beam.node)
    opts = beam.options(local_iterations=1, damping=damping)
    bound = P.step_bound(beam, case, opts)
    # Where the float's own decisions sit within the C's error of a threshold, the two may
    # take different branches: the bound covers the arithmetic, not a different branch.
    assume(P.clear_of_thresholds(bound))
    return case, opts, bound


# -------------------------------------------------------------- one window solve


#: Found before the float reference took the firmware's at-limit slack (ik._Problem.
#: limit_slack): element 1 sits 1.2e-7 rad inside the bend limit after the wire's
#: rounding; the C froze it, the float (1e-12 relative slack) moved and clipped it, and
#: the two steps differed by 0.28 rad.
AT_LIMIT_SLACK = P.Beam(
    8, 85670925, [291742, -322934, 410692, 238306, -184970, 410692, 150532, 410692],
    [-49410, -200531, 134965, -1547, -26387, 41917, 144133, -85954],
    P.unwire([841592437, -589991440, 231557900, 207206936], [1904, 23672, 31070]),
    False, False, 3, 1)


def _configured(n: int, bend: float, twist: float, goal_config: str, node: int) -> P.Beam:
    """A uniform beam of 5 cm elements (bend as a fraction of the limit) solving for a
    configuration's tip: the corners the strategy may rarely hit exactly."""
    from robomat.reference import configurations

    length_q30 = int(round(0.05 * P.Q30))
    kq = int(round(bend * THETA_MAX / 0.05 * P.Q16))
    tq = int(round(twist * P.Q16))
    goal = configurations.get(goal_config).goal(n, 0.05)
    return P.Beam(n, length_q30, [kq] * n, [tq] * n, goal, False, False, 3, node)


@settings(max_examples=examples(150))
@given(beam=beams(), damping=DAMPINGS)
@example(beam=AT_LIMIT_SLACK, damping=0.05)
@example(beam=_configured(10, 0.0, 0.0, "d", 0), damping=0.2)        # straight, kappa = 0
@example(beam=_configured(10, 1e-7, 0.0, "a", 2), damping=0.05)      # next to kappa = 0
@example(beam=_configured(10, -1.0, 0.0, "d", 4), damping=0.05)      # at the limit, wrong side
@example(beam=_configured(12, 0.3, math.pi - 1e-5, "c", 5), damping=0.05)  # twist wrap
@example(beam=_configured(12, 0.3, -math.pi, "j", 2), damping=0.05)  # twist wrap
def test_window_step_is_within_the_derived_bound_of_the_float_step(
        beam: P.Beam, damping: float) -> None:
    """Every value the window solve leaves (own and the ones handed on) is within the
    bound of the float node's at the same inputs; twists compared modulo 2 pi."""
    case, opts, bound = _window_setup(beam, damping)
    c = P.c_window(beam, case, opts)
    f = P.float_window(beam, case, opts)
    assert len(c.values) == len(f.values)
    for (kc, tc), (kf, tf) in zip(c.values, f.values, strict=True):
        assert abs(kc - kf) * beam.length <= bound.theta_rad, (kc, kf, bound)
        assert abs(_wrapped(tc - tf)) <= bound.tau_rad, (tc, tf, bound)
        assert abs(kc) * beam.length <= THETA_MAX + beam.length * 2.0**-16
        assert -math.pi <= tc < math.pi


@settings(max_examples=examples(100))
@given(beam=beams(), damping=DAMPINGS)
def test_window_step_never_raises_the_error_beyond_the_bound_where_the_float_lowers_it(
        beam: P.Beam, damping: float) -> None:
    """Where the float step lowers the weighted tip error, the C's step leaves it at most
    |J| times the step bound above its start (float kinematics, the window's prefix and
    suffix as the wire carries them)."""
    case, opts, bound = _window_setup(beam, damping)
    node, prob = P.float_node(beam, case, opts)
    prefix = P.unwire(case.prefix_q, case.prefix_p) if case.s else np.eye(4)

    def weighted_error(values: list[tuple[float, float]]) -> float:
        k = np.array([v[0] for v in values])
        t = np.array([v[1] for v in values])
        return math.sqrt(prob.cost(prefix @ kin.tip_pose(k, t, prob.length) @ node.suffix))

    start = weighted_error([(a / P.Q16, b / P.Q16) for a, b in case.values_q16])
    f = P.float_window(beam, case, opts)
    assume(weighted_error(f.values) < start)
    c = P.c_window(beam, case, opts)
    # |d e / d theta|, |d e / d tau| <= W (the lever over the position scale L / W is at
    # most W) in each position row and 1 in each rotation row
    lipschitz = math.sqrt(W_ROWS(prob)) * math.sqrt(2 * len(c.values))
    assert weighted_error(c.values) <= start + lipschitz * max(bound.theta_rad,
                                                               bound.tau_rad)


def W_ROWS(prob: ik._Problem) -> float:  # noqa: N802 - a formula's name
    """sum over the problem's rows of the largest |d e_row / d q|^2: W^2 per position row,
    1 per rotation row."""
    return sum(ik.POSITION_WEIGHT ** 2 if r < 3 else 1.0 for r in prob.rows)


@settings(max_examples=examples(100))
@given(beam=beams(), damping=DAMPINGS)
def test_message_after_the_solve_decodes_to_the_float_nodes_message(
        beam: P.Beam, damping: float) -> None:
    """The prefix message a node sends on: its values are the solve's (within the step
    bound, above), its pose decodes to prefix @ T(q_s) of the value it committed within
    the wire's resolution (half a Q16.16 LSB per coordinate, the Q2.30 quaternion's
    rounding) plus the element's arithmetic error."""
    case, opts, bound = _window_setup(beam, damping)
    c = P.c_window(beam, case, opts)
    if c.prefix_q is None:  # the tip sends a suffix, checked below
        assert c.tip_error is not None and c.tip_error >= 0.0
        return
    prefix = P.unwire(case.prefix_q, case.prefix_p) if case.s else np.eye(4)
    kq, tq = c.values[0]
    want = prefix @ kin.element_transform(kq, tq, beam.length)
    got = ik.pose_from_wire(np.array(c.prefix_q), np.array(c.prefix_p))
    rot_err = float(np.max(np.abs(got[:3, :3] - want[:3, :3])))
    pos_err = float(np.max(np.abs(got[:3, 3] - want[:3, 3])))
    # quaternion: 4 roundings of 2^-31, an entry of R sums 2 products: 8 2^-31 (+ the
    # decode's and the element's arithmetic, P.EPS_ENTRY + 2e-8)
    assert rot_err <= 8 * 2.0**-31 + P.EPS_ENTRY + 2e-8
    assert pos_err <= 2.0**-17 + P.EPS_ENTRY * np.linalg.norm(prefix[:3, 3]) + 3e-8 * \
        beam.length + 1e-9
    f = P.float_window(beam, case, opts)
    for (kc, tc), (kf, tf) in zip(c.values[1:], f.values[1:], strict=True):
        assert abs(kc - kf) * beam.length <= bound.theta_rad
        assert abs(_wrapped(tc - tf)) <= bound.tau_rad


@settings(max_examples=examples(60))
@given(beam=beams())
def test_suffix_message_decodes_to_the_float_nodes_suffix(beam: P.Beam) -> None:
    """Node j's backward message: the values ahead exactly, T_{j+m-1} @ suffix within the
    wire's resolution and the element's arithmetic."""
    mod = P.lib()
    ffi, c = mod.ffi, mod.lib
    n, m = beam.n, min(beam.window, beam.n)
    j = n // 2
    buf = ffi.new("uint8_t[]", c.rm_ik_node_size() * 2)
    nodes = ffi.cast("rm_ik_node_t *", buf)
    pair = ffi.new("rm_ik_pair_t *")
    case = P.window_case(beam, j)
    pair.kappa_q16, pair.tau_q16 = case.values_q16[0]
    assert c.rm_ik_node_init(nodes, j, n, m, beam.length_q30, pair[0], ffi.NULL) == 0
    assert c.rm_ik_on_suffix(nodes, P.suffix_msg(ffi, case)) == 0
    out = ffi.new("rm_ik_suffix_msg_t *")
    c.rm_ik_make_suffix(nodes, 1234, 1, 7, out)
    node, _ = P.float_node(beam, case, beam.options())
    want = node.make_suffix(0.0, True, 7)
    assert (out.error_q24, out.done, out.sweep) == (1234, 1, 7)
    assert [(out.ahead[i].kappa_q16, out.ahead[i].tau_q16) for i in range(out.ahead_count)] \
        == [(round(k * P.Q16), round(t * P.Q16)) for k, t in want.ahead]
    got = ik.pose_from_wire(np.array([out.quat_q30[i] for i in range(4)]) / P.Q30,
                            np.array([out.position_q16[i] for i in range(3)]) / P.Q16)
    ref = ik.pose_from_wire(want.quat, want.position)
    assert np.max(np.abs(got[:3, :3] - ref[:3, :3])) <= 8 * 2.0**-31 + P.EPS_ENTRY + 2e-8
    lever = float(np.linalg.norm(ref[:3, 3]))
    assert np.max(np.abs(got[:3, 3] - ref[:3, 3])) <= 2.0**-17 + P.EPS_ENTRY * lever + \
        3e-8 * beam.length + 1e-9


# ------------------------------------------------------------------- one whole sweep


def sweep_bound(beam: P.Beam, prob: ik._Problem) -> float:
    """docs/fixed_point.md: each window's accept test is exact on the error it measures,
    which differs from the true one (float kinematics of the committed Q16.16 values) by
    what the hops' roundings and the window's arithmetic put into it, delta_s; then the
    sweep's true error rises by at most 2 sum_s delta_s. A hop rounds the position to
    Q16.16 (sqrt(3) 2^-17 m) and the rotation to the Q2.30 quaternion and its decode
    (EPS_ROT / 2), which turns the rest of the chain (lever (n - j) l); the committed
    values' rounding (half an LSB each, through |J| as above) adds its part."""
    n, length = beam.n, beam.length
    w, rows = ik.POSITION_WEIGHT, len(prob.rows)
    eps_q = P.EPS_ROT / 2.0
    hops = [w * (math.sqrt(3.0) * 2.0**-17 + eps_q * (n - j) * length) / (n * length) + eps_q
            for j in range(n)]
    per_window = math.sqrt(rows) * (sum(hops) + w * 3.0 * P.EPS_ROT + 2.0**-26)
    rounding = math.sqrt(W_ROWS(prob)) * math.sqrt(6.0) * 2.0**-17 * (1.0 + length)
    windows = n - beam.window + 1
    return 2.0 * windows * (per_window + rounding)


@settings(max_examples=examples(25))
@given(beam=beams(max_n=40))
def test_sweep_never_raises_the_error_beyond_the_bound_where_the_float_sweep_lowers_it(
        beam: P.Beam) -> None:
    """One forward and backward pass of the whole chain (rm_ik_chain_solve, one sweep)
    from the drawn values: the true weighted tip error after it is at most the bound above
    its start wherever the float sweep from the same values lowers it."""
    beam.window = min(beam.window, beam.n)
    opts = dict(planar=beam.planar, position_only=beam.position_only, max_iterations=1,
                window=beam.window)
    k0, t0 = beam.kappa, beam.tau
    gq, gp = P.wire(beam.goal)
    goal = P.unwire(gq, gp)  # both solve for the goal the wire carries
    prob = ik._problem(goal, beam.n, beam.length, beam.options())
    start = math.sqrt(prob.cost(kin.tip_pose(k0, t0, beam.length)))
    ref = ik.solve(goal, beam.n, beam.length, kappa0=k0, tau0=t0, **opts)
    after_float = math.sqrt(prob.cost(kin.tip_pose(ref.kappa, ref.tau, beam.length)))
    assume(after_float < start)
    got = fk.solve_distributed(goal, beam.n, beam.length, kappa0=k0, tau0=t0, symmetric=False,
                               **opts)
    after = math.sqrt(prob.cost(kin.tip_pose(got.kappa, got.tau, beam.length)))
    assert after <= start + sweep_bound(beam, prob), (after, start, after_float)
    assert np.all(np.abs(got.kappa) * beam.length <= THETA_MAX + beam.length * 2.0**-16)


def symmetric_sweep_bound(beam: P.Beam, prob: ik._Problem) -> float:
    """The bound above for the symmetric schedule's sweep (rm_ik_on_forward /
    rm_ik_on_backward): twice the windows (both passes solve), each hop rounded to the pass
    grid (quaternion entries to 2^-22, positions to 2^(shift - 16) m, rm_ik.h) instead of
    the wire's Q2.30 / Q16.16, plus the hints' rounding: a window starts from the m - 1
    values the window before left rounded to Q3.13 rad (half an LSB, 2^-14, on the bend and
    the twist), which moves its start's weighted error by at most sqrt(W^2 + 1) 2^-14 per
    degree of freedom (lever <= n l), and its accept test keeps the cost at or below that
    start."""
    n, length = beam.n, beam.length
    w, rows = ik.POSITION_WEIGHT, len(prob.rows)
    beam_q16 = int(length * n * P.Q16)
    shift = 0
    while (beam_q16 >> shift) >= 1 << 22:
        shift += 1
    eps_q = P.EPS_ROT / 2.0 + math.sqrt(3.0) * 2.0**-22
    hops = [w * (math.sqrt(3.0) * 2.0**(shift - 17) + eps_q * (n - j) * length) / (n * length)
            + eps_q for j in range(n)]
    per_window = math.sqrt(rows) * (sum(hops) + w * 3.0 * P.EPS_ROT + 2.0**-26)
    rounding = math.sqrt(W_ROWS(prob)) * math.sqrt(6.0) * 2.0**-17 * (1.0 + length)
    hints = (beam.window - 1) * 2 * math.hypot(w, 1.0) * 2.0**-14
    windows = 2 * (n - beam.window + 1)
    return 2.0 * windows * (per_window + rounding) + windows * hints


@settings(max_examples=examples(25))
@given(beam=beams(max_n=40))
def test_symmetric_sweep_never_raises_the_error_beyond_its_bound(beam: P.Beam) -> None:
    """One sweep of the symmetric schedule (a forward and a solving backward pass) from the
    drawn values: the true weighted tip error after it is at most the bound above its
    start wherever the float symmetric sweep from the same values lowers it, and the bends
    stay within the limit."""
    beam.window = min(beam.window, beam.n)
    opts = dict(planar=beam.planar, position_only=beam.position_only, max_iterations=1,
                window=beam.window)
    k0, t0 = beam.kappa, beam.tau
    gq, gp = P.wire(beam.goal)
    goal = P.unwire(gq, gp)
    prob = ik._problem(goal, beam.n, beam.length, beam.options())
    start = math.sqrt(prob.cost(kin.tip_pose(k0, t0, beam.length)))
    ref = ik.solve(goal, beam.n, beam.length, kappa0=k0, tau0=t0, method="symmetric", **opts)
    after_float = math.sqrt(prob.cost(kin.tip_pose(ref.kappa, ref.tau, beam.length)))
    assume(after_float < start)
    got = fk.solve_distributed(goal, beam.n, beam.length, kappa0=k0, tau0=t0, **opts)
    after = math.sqrt(prob.cost(kin.tip_pose(got.kappa, got.tau, beam.length)))
    assert after <= start + symmetric_sweep_bound(beam, prob), (after, start, after_float)
    assert np.all(np.abs(got.kappa) * beam.length <= THETA_MAX + beam.length * 2.0**-16)


def _check_teacher_forced_sweep(beam: P.Beam, opts: ik.IKOptions, sweeps: int = 1
                                 ) -> tuple[int, int]:
    """The C chain's sweep(s), every node's step compared with the float node's from the
    state the C node had at that moment (docs/fixed_point.md, "A sweep's values, window
    by window"): each window update within the window bound B of the float update from
    the same inputs, a node past the last window committing its handed value exactly,
    every message (forward and backward) within the wire's resolution of the float node's
    from the same state, the tip's error within its arithmetic of the float error of the
    same tip. Returns (windows compared with B, window solves)."""
    trace = P.c_sweep(beam, opts, sweeps)
    assert len(trace.windows) == beam.n * sweeps
    compared = solves = 0
    for w in trace.windows:
        case = w.case
        if not w.solved:
            assert w.outcome.values[0] == (case.values_q16[0][0] / P.Q16,
                                           case.values_q16[0][1] / P.Q16)
        else:
            solves += 1
            # the inputs recorded are the whole state the step depends on: a fresh node
            # given them alone does exactly what the chain's node did
            assert P.c_window(beam, case, opts) == w.outcome
            bound = P.step_bound(beam, case, opts)
            if P.clear_of_thresholds(bound):
                compared += 1
                f = P.float_window(beam, case, opts)
                assert len(f.values) == len(w.outcome.values)
                for (kc, tc), (kf, tf) in zip(w.outcome.values, f.values, strict=True):
                    assert abs(kc - kf) * beam.length <= bound.theta_rad, \
                        (case.s, kc, kf, bound)
                    assert abs(_wrapped(tc - tf)) <= bound.tau_rad, (case.s, tc, tf, bound)
        for kc, tc in w.outcome.values:
            assert abs(kc) * beam.length <= THETA_MAX + beam.length * 2.0**-16 or \
                not w.solved
            assert -math.pi <= tc < math.pi
        prefix = P.unwire(case.prefix_q, case.prefix_p) if case.s else np.eye(4)
        kq, tq = w.outcome.values[0]
        tip = prefix @ kin.element_transform(kq, tq, beam.length)
        if w.outcome.prefix_q is None:  # the tip: its error, measured from the same tip
            assert case.s == beam.n - 1 and w.tip_error_q24 is not None
            err = P.float_tip_error(beam, case, (kq, tq), opts)
            assert abs(w.tip_error_q24 / P.Q24 - err) <= P.tip_error_bound(beam, opts, err)
            continue
        got = ik.pose_from_wire(np.array(w.outcome.prefix_q), np.array(w.outcome.prefix_p))
        rot, pos = P.pose_distance(got, tip)
        assert rot <= P.wire_rotation_bound(), (case.s, rot)
        assert pos <= P.wire_position_bound(float(np.linalg.norm(prefix[:3, 3])),
                                            beam.length), (case.s, pos)
    assert len(trace.suffixes) == (beam.n - 1) * (sweeps + 1)
    for hop in trace.suffixes:
        want = P.float_suffix(beam, hop, opts)
        assert hop.ahead_q16 == [(round(k * P.Q16), round(t * P.Q16)) for k, t in want.ahead]
        got = P.unwire(hop.quat_q30, hop.position_q16)
        ref = ik.pose_from_wire(want.quat, want.position)
        rot, pos = P.pose_distance(got, ref)
        assert rot <= P.wire_rotation_bound(), (hop.j, rot)
        assert pos <= P.wire_position_bound(float(np.linalg.norm(ref[:3, 3])), beam.length), \
            (hop.j, pos)
    last = trace.suffixes[-(beam.n - 1):]
    assert all((h.error_q24, h.done, h.sweep) == (trace.sent_error_q24, trace.sent_done,
                                                   sweeps) for h in last)
    return compared, solves


#: Found by this property (hypothesis's long profile): a straight 52-element planar,
#: position-only beam of 5 mm elements, window 1, damping 0.0125. Node 50's window has
#: two rows and one column, an error J cannot reduce, so y = A^-1 e is large (~200) and
#: the Q32 rounding of A's entries moved the C's step by 7e-6 rad; the window bound did
#: not count that rounding (now ikprops.step_bound does: W^2 2^-33 an entry).
TIP_WINDOW_LARGE_Y = P.Beam(
    52, 5368709, [0] * 52, [0] * 52,
    np.array([[0.99373705, 0.0, 0.11174384, -0.00724309], [0.0, 1.0, 0.0, 0.0],
              [-0.11174384, 0.0, 0.99373705, 0.25942508], [0.0, 0.0, 0.0, 1.0]]),
    True, True, 1, 0)


@settings(max_examples=examples(40))
@given(beam=beams(), damping=DAMPINGS, sweeps=st.integers(1, 2))
@example(beam=TIP_WINDOW_LARGE_Y, damping=0.0125, sweeps=1)
@example(beam=AT_LIMIT_SLACK, damping=0.05, sweeps=1)
@example(beam=_configured(10, 0.0, 0.0, "d", 0), damping=0.05, sweeps=2)
@example(beam=_configured(12, 0.3, math.pi - 1e-5, "c", 0), damping=0.05, sweeps=1)
def test_sweep_every_window_is_within_the_window_bound_of_the_float_step_from_its_state(
        beam: P.Beam, damping: float, sweeps: int) -> None:
    """One whole sweep of the C chain (one LM step per window; a second sweep from where
    the first left the chain), the float reference re-synchronised to the C's state at
    every window: each window update is within the window bound of the float update from
    the same inputs (where the float's decisions are clear of their thresholds), and every
    decoded pass message within the format's resolution of the float node's from the
    same state."""
    beam.window = min(beam.window, beam.n)
    opts = beam.options(local_iterations=1, damping=damping)
    compared, solves = _check_teacher_forced_sweep(beam, opts, sweeps)
    assert solves == (beam.n - beam.window + 1) * sweeps
    assume(compared > 0)


# --------------------------------------------------------- saturation, not wrapping

INT32_MAX = 2**31 - 1
EXTREME_Q16 = st.sampled_from([INT32_MAX, -INT32_MAX - 1, 2**30, -(2**30), 1, -1, 0])


@st.composite
def extreme_inputs(draw: st.DrawFn) -> dict:
    """Values, poses and goals at and beyond the ends of their formats."""
    n = draw(st.integers(1, 64))
    return {
        "n": n,
        "window": min(draw(st.integers(1, 3)), n),
        "length_q30": draw(st.sampled_from([1, 2**20, 2**30, 2**31 - 1])),
        "index": draw(st.integers(0, n - 1)),
        "value": (draw(EXTREME_Q16), draw(EXTREME_Q16)),
        "ahead": draw(st.lists(st.tuples(EXTREME_Q16, EXTREME_Q16), max_size=2)),
        "handed": draw(st.lists(st.tuples(EXTREME_Q16, EXTREME_Q16), max_size=2)),
        "quat": draw(st.lists(st.sampled_from([2**30, -(2**30), 2**31 - 1, 0, 1]),
                              min_size=4, max_size=4)),
        "pos": draw(st.lists(EXTREME_Q16, min_size=3, max_size=3)),
        "goal_pos": draw(st.lists(EXTREME_Q16, min_size=3, max_size=3)),
        "flags": draw(st.integers(0, 3)),
        "damping_q24": draw(st.sampled_from([1, 838861, 2**32 - 1])),
        "theta_max_q28": draw(st.sampled_from([1, 134217728, 843314856])),
    }


def run_extreme(x: dict) -> None:
    """One node's handlers on extreme inputs: whatever they answer, every value they
    leave is inside its format's range and its limits (a wrapped value would not be:
    a bend past the limit, a twist outside [-pi, pi), a position of the wrong sign)."""
    mod = _native.load()
    ffi, c = mod.ffi, mod.lib
    buf = ffi.new("uint8_t[]", c.rm_ik_node_size())
    node = ffi.cast("rm_ik_node_t *", buf)
    opts = ffi.new("rm_ik_options_t *")
    c.rm_ik_options_default(opts)
    opts.damping_q24 = x["damping_q24"]
    opts.theta_max_rad_q28 = x["theta_max_q28"]
    pair = ffi.new("rm_ik_pair_t *")
    pair.kappa_q16, pair.tau_q16 = x["value"]
    if c.rm_ik_node_init(node, x["index"], x["n"], x["window"], x["length_q30"], pair[0],
                         opts) != 0:
        return
    goal = ffi.new("rm_ik_goal_msg_t *")
    goal.quat_q30[0] = 1 << 30
    for i in range(3):
        goal.position_q16[i] = x["goal_pos"][i]
    goal.flags = x["flags"]
    assert c.rm_ik_set_goal(node, goal) == 0
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    for i in range(4):
        smsg.quat_q30[i] = x["quat"][i]
    for i in range(3):
        smsg.position_q16[i] = x["pos"][i]
    ahead = x["ahead"][: x["window"] - 1]
    smsg.ahead_count = len(ahead)
    for i, (kq, tq) in enumerate(ahead):
        smsg.ahead[i].kappa_q16, smsg.ahead[i].tau_q16 = kq, tq
    smsg.error_q24 = 5
    smsg.sweep = 1
    assert c.rm_ik_on_suffix(node, smsg) == 0
    pmsg = ffi.new("rm_ik_prefix_msg_t *")
    for i in range(4):
        pmsg.quat_q30[i] = x["quat"][3 - i]
    for i in range(3):
        pmsg.position_q16[i] = x["pos"][2 - i]
    handed = x["handed"][: x["window"] - 1]
    pmsg.window_count = len(handed)
    for i, (kq, tq) in enumerate(handed):
        pmsg.window[i].kappa_q16, pmsg.window[i].tau_q16 = kq, tq
    pmsg.sweep = 2
    out = ffi.new("rm_ik_prefix_msg_t *")
    err = ffi.new("uint32_t *")
    done = ffi.new("uint8_t *")
    rc = c.rm_ik_on_prefix(node, ffi.NULL if x["index"] == 0 else pmsg, out, err, done)
    assert rc in (0, 1)
    length = x["length_q30"] / P.Q30
    limit = x["theta_max_q28"] / P.Q28
    solved = x["index"] + x["window"] <= x["n"]
    values = [c.rm_ik_node_value(node)]
    if rc == 1:
        values += [out.window[i] for i in range(out.window_count)]
        for i in range(4):
            assert -(1 << 30) <= out.quat_q30[i] <= 1 << 30
        assert out.quat_q30[0] >= 0
    if solved:
        # A step moves a bend only within the limit (a rejected step leaves a start beyond
        # it where it was, as the float node does; the start itself saturates at 4 rad);
        # kappa saturates at the Q16.16 ends when theta / l does not fit.
        starts = [x["value"]] + x["ahead"][: x["window"] - 1]
        if x["index"] > 0:
            starts += handed
        start_theta = max(min(abs(k / P.Q16) * length, 4.0) for k, _ in starts)
        for v in values:
            assert abs(v.kappa_q16 / P.Q16) * length <= max(limit, start_theta) + \
                length * 2.0**-16 + 2.0**-27 or abs(v.kappa_q16) == INT32_MAX
            assert -205888 <= v.tau_q16 < 205888  # [-pi, pi) in Q16.16
    suffix = ffi.new("rm_ik_suffix_msg_t *")
    c.rm_ik_make_suffix(node, 7, 0, 3, suffix)
    for i in range(4):
        assert -(1 << 30) <= suffix.quat_q30[i] <= 1 << 30


#: Examples that once failed, kept (hypothesis's database is not in the repository).
#: 1: zero damping (1 LSB of Q8.24) on a one-element window of a 1e-9 m element, bend and
#: twist at INT32_MAX, the goal and the suffix 32 km out: the Cholesky's forward
#: substitution subtracted INT64_MAX from a large negative sum, a signed overflow that
#: UBSan stopped at (rm_ik.c dls_solve; since then add_sat64 / sub_sat64).
#: 2: the same node with the bend limit 1 LSB and l = 1 LSB: a rejected step leaves a
#: start beyond the limit where it was (as the float node does), which the first version of
#: the property's limit check did not allow.
FOUND_EXAMPLES = [
    {"n": 1, "window": 1, "length_q30": 1, "index": 0, "value": (INT32_MAX, INT32_MAX),
     "ahead": [], "handed": [], "quat": [2**30] * 4, "pos": [INT32_MAX] * 3,
     "goal_pos": [INT32_MAX] * 3, "flags": 0, "damping_q24": 1, "theta_max_q28": 1},
    {"n": 1, "window": 1, "length_q30": 1, "index": 0, "value": (2**30, INT32_MAX),
     "ahead": [], "handed": [], "quat": [2**30] * 4, "pos": [INT32_MAX] * 3,
     "goal_pos": [INT32_MAX] * 3, "flags": 0, "damping_q24": 1, "theta_max_q28": 1},
    {"n": 1, "window": 1, "length_q30": 2**31 - 1, "index": 0,
     "value": (INT32_MAX, -INT32_MAX - 1), "ahead": [], "handed": [], "quat": [0, 0, 0, 0],
     "pos": [INT32_MAX] * 3, "goal_pos": [-INT32_MAX - 1] * 3, "flags": 0,
     "damping_q24": 2**32 - 1, "theta_max_q28": 843314856},
]


def _with_found_examples(test):  # noqa: ANN001, ANN202 - a decorator
    for x in FOUND_EXAMPLES:
        test = example(x=x)(test)
    return test


@settings(max_examples=examples(200))
@given(x=extreme_inputs())
@_with_found_examples
def test_extreme_inputs_saturate_instead_of_wrapping(x: dict) -> None:
    run_extreme(x)


SANITIZED_RUN = """
import sys
sys.path[:0] = {paths!r}
from hypothesis import given, settings, HealthCheck
import test_fw_ik_props as T
@settings(max_examples={count}, derandomize=True, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(x=T.extreme_inputs())
def run(x):
    T.run_extreme(x)
for x in T.FOUND_EXAMPLES:
    T.run_extreme(x)
run()
print("ok")
"""


def test_extreme_inputs_have_no_signed_overflow_under_ubsan() -> None:
    """The same extreme inputs through the -fsanitize=address,undefined build, which stops
    at the first signed overflow (-fno-sanitize-recover): every overflow path saturates
    (a wrap would be a signed overflow in C, undefined, and reported here)."""
    here = Path(__file__).parent
    script = SANITIZED_RUN.format(paths=[str(here)], count=examples(60))
    result = subprocess.run([sys.executable, "-c", script], env=_native.sanitizer_env(),
                            capture_output=True, text=True, timeout=900, cwd=here)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("ok")


@pytest.mark.parametrize("n", [3, 10])
def test_the_bound_is_tight_where_the_window_is_well_conditioned(n: int) -> None:
    """Where the damped problem is well conditioned (configuration c, damping 3.2, a value
    a window reaches after rejected steps) the arithmetic part of the bound is below a
    Q16.16 LSB, so a C step off by one twist LSB fails the property above (a truncating
    instead of rounding twist conversion does; docs/fixed_point.md lists the mutations
    it catches). At the default damping 0.05 it is 4e-5 .. 1.5e-3 rad (the DLS's gain)."""
    from robomat.reference import configurations

    length = 0.05
    k, t = configurations.get("c").profile(n, length)
    goal = configurations.get("c").goal(n, length)
    lq = int(round(length * P.Q30))
    beam = P.Beam(n, lq, [int(round(v * P.Q16)) for v in k],
                  [int(round(v * P.Q16)) for v in t], goal, False, False, 3)
    case = P.window_case(beam, 0)
    bound = P.step_bound(beam, case, beam.options(local_iterations=1, damping=3.2))
    assert bound.arithmetic_rad < 2.0**-17
    assert bound.tau_rad < 2.0**-16
