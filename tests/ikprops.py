"""The harness of tests/test_fw_ik_props.py: one node's window solve and one whole sweep,
run by the fixed-point C (rm_ik through cffi) and by the float reference (robomat.reference.ik.Node)
from the *same* inputs (the C's: Q16.16 values, the wire poses, the Q2.30 length), and the
error bound of docs/fixed_point.md ("How far the fixed-point step may be from the float
step") computed for each example from the formats and the float problem's conditioning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robomat import _native
from robomat.reference import ik
from robomat.reference import kinematics as kin

Q16 = float(1 << 16)
Q24 = float(1 << 24)
Q28 = float(1 << 28)
Q30 = float(1 << 30)
W = ik.POSITION_WEIGHT

# The C's arithmetic errors on the poses a window solve starts from, twice the largest
# measured in docs/fixed_point.md: a wire pose decoded (re-orthonormalised) 1.4e-8 per
# rotation entry, an element 4.9e-9 (rotation) and 1.8e-8 l (position), the rotation log
# 1.2e-8 rad. EPS_ROT bounds the rotation error [rad] of the window's tip as the C
# measures it: two decoded poses and m <= 3 elements (an entry error e turns a frame by at
# most sqrt(3) e), the product's rounding and the log.
EPS_ENTRY = 3e-8
EPS_ELEMENT = 1e-8
EPS_ROT = math.sqrt(3.0) * (2 * EPS_ENTRY + 3 * EPS_ELEMENT) + 2.5e-8 + 3 * 2.0**-30


def lib():
    return _native.load()


@dataclass
class Beam:
    """A drawn problem: n elements of length l (as Q2.30), values in Q16.16, a goal."""

    n: int
    length_q30: int
    kappa_q16: list[int]
    tau_q16: list[int]
    goal: np.ndarray          # 4x4 (the float pose; the C gets its wire form)
    planar: bool
    position_only: bool
    window: int
    node: int = 0             # the window solve's node s (0 <= s <= n - window)

    @property
    def length(self) -> float:
        return self.length_q30 / Q30

    @property
    def kappa(self) -> np.ndarray:
        return np.array(self.kappa_q16) / Q16

    @property
    def tau(self) -> np.ndarray:
        return np.array(self.tau_q16) / Q16

    def options(self, **kw: object) -> ik.IKOptions:
        return ik.IKOptions(planar=self.planar, position_only=self.position_only, **kw)


def wire(pose: np.ndarray) -> tuple[list[int], list[int]]:
    """The C's wire form of a pose (as rm_pose_to_wire would round a float pose)."""
    quat, pos = ik.pose_to_wire(pose)
    q = [max(-(1 << 30), min(1 << 30, int(round(v * Q30)))) for v in quat]
    p = [int(round(v * Q16)) for v in pos]
    return q, p


def unwire(q: list[int], p: list[int]) -> np.ndarray:
    return ik.pose_from_wire(np.array(q, dtype=float) / Q30, np.array(p, dtype=float) / Q16)


def goal_flags(beam: Beam) -> int:
    return (1 if beam.planar else 0) | (2 if beam.position_only else 0)


def float_problem(beam: Beam, goal_q: list[int], goal_p: list[int],
                  opts: ik.IKOptions) -> ik._Problem:
    """The float problem at the C's goal (the goal as the wire carries it)."""
    return ik._problem(unwire(goal_q, goal_p), beam.n, beam.length, opts)


@dataclass
class WindowCase:
    """Node s's window solve: its inputs as wire values, and both outcomes."""

    s: int
    m: int
    prefix_q: list[int]
    prefix_p: list[int]
    suffix_q: list[int]
    suffix_p: list[int]
    values_q16: list[tuple[int, int]]   # q_s .. q_{s+count-1}: handed + own + ahead


def window_case(beam: Beam, s: int) -> WindowCase:
    """The inputs node s sees in a sweep over the beam's values: the prefix pose T_0..T_{s-1}
    and the suffix T_{s+m}..T_{n-1} in their wire form, the window's values."""
    n, m, length = beam.n, beam.window, beam.length
    k, t = beam.kappa, beam.tau
    prefix = kin.tip_pose(k[:s], t[:s], length) if s else np.eye(4)
    suffix = kin.tip_pose(k[s + m:], t[s + m:], length) if s + m < n else np.eye(4)
    pq, pp = wire(prefix)
    sq, sp = wire(suffix)
    count = min(m, n - s)
    vals = [(beam.kappa_q16[i], beam.tau_q16[i]) for i in range(s, s + count)]
    return WindowCase(s, m, pq, pp, sq, sp, vals)


@dataclass
class WindowOutcome:
    values: list[tuple[float, float]]   # (kappa [1/m], tau [rad]) of the window after
    prefix_q: list[float] | None        # the message on (None at the tip)
    prefix_p: list[float] | None
    tip_error: float | None             # at the tip: the scaled error norm it reports


def suffix_msg(ffi: Any, case: WindowCase) -> Any:
    """The IK_SUFFIX a window's node receives in ``case``: the suffix pose on the wire and
    the values of the window's other nodes (error left for the caller)."""
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    for i in range(4):
        smsg.quat_q30[i] = case.suffix_q[i]
    for i in range(3):
        smsg.position_q16[i] = case.suffix_p[i]
    ahead = case.values_q16[1:]
    smsg.ahead_count = len(ahead)
    for i, (kq, tq) in enumerate(ahead):
        smsg.ahead[i].kappa_q16, smsg.ahead[i].tau_q16 = kq, tq
    return smsg


def c_window(beam: Beam, case: WindowCase, opts: ik.IKOptions) -> WindowOutcome:
    """rm_ik's node s: init, the goal, the suffix message from s + 1, the prefix message
    from s - 1 (none at the base), one forward step."""
    from robomat.firmware import kinematics as fk

    mod = lib()
    ffi, c = mod.ffi, mod.lib
    buf = ffi.new("uint8_t[]", c.rm_ik_node_size())
    node = ffi.cast("rm_ik_node_t *", buf)
    copts = fk._options(opts, ffi, c)
    pair = ffi.new("rm_ik_pair_t *")
    pair.kappa_q16, pair.tau_q16 = case.values_q16[0]
    assert c.rm_ik_node_init(node, case.s, beam.n, case.m, beam.length_q30, pair[0], copts) == 0
    goal = ffi.new("rm_ik_goal_msg_t *")
    gq, gp = wire(beam.goal)
    for i in range(4):
        goal.quat_q30[i] = gq[i]
    for i in range(3):
        goal.position_q16[i] = gp[i]
    goal.flags = goal_flags(beam)
    assert c.rm_ik_set_goal(node, goal) == 0
    smsg = suffix_msg(ffi, case)
    smsg.error_q24 = c.RM_IK_ERROR_UNMEASURED
    assert c.rm_ik_on_suffix(node, smsg) == 0
    out = ffi.new("rm_ik_prefix_msg_t *")
    err = ffi.new("uint32_t *")
    done = ffi.new("uint8_t *")
    if case.s == 0:
        rc = c.rm_ik_on_prefix(node, ffi.NULL, out, err, done)
    else:
        pmsg = ffi.new("rm_ik_prefix_msg_t *")
        for i in range(4):
            pmsg.quat_q30[i] = case.prefix_q[i]
        for i in range(3):
            pmsg.position_q16[i] = case.prefix_p[i]
        handed = case.values_q16[: case.m - 1]
        pmsg.window_count = len(handed)
        for i, (kq, tq) in enumerate(handed):
            pmsg.window[i].kappa_q16, pmsg.window[i].tau_q16 = kq, tq
        pmsg.sweep = 1
        rc = c.rm_ik_on_prefix(node, pmsg, out, err, done)
    assert rc in (0, 1)
    own = c.rm_ik_node_value(node)
    values = [(own.kappa_q16 / Q16, own.tau_q16 / Q16)]
    if rc == 0:
        return WindowOutcome(values, None, None, err[0] / Q24)
    values += [(out.window[i].kappa_q16 / Q16, out.window[i].tau_q16 / Q16)
               for i in range(out.window_count)]
    return WindowOutcome(values, [out.quat_q30[i] / Q30 for i in range(4)],
                         [out.position_q16[i] / Q16 for i in range(3)], None)


def effective_damping(damping: float) -> float:
    """The damping the C's first step uses, as a float: lambda rounded to Q8.24, then
    (lambda / W)^2 formed in Q32 as rm_ik_window.c's solve_window does (a truncating shift of
    the Q48 square, times 1 / W^2 in Q32, rounded). At lambda = 1e-3 this Q32 square has
    5 significant bits: an input of the C's step, given to the float step as it is."""
    d_q24 = max(1, int(round(damping * Q24)))
    hundredth_q32 = 42949673
    sq_q32 = (d_q24 * d_q24) >> 16
    mu_q32 = ((sq_q32 * hundredth_q32) + (1 << 31)) >> 32
    return W * math.sqrt(mu_q32 / 2.0**32)


def as_float_opts(opts: ik.IKOptions) -> ik.IKOptions:
    """The float node's options at the C's inputs: the damping as the C forms it."""
    from dataclasses import replace

    return replace(opts, damping=effective_damping(opts.damping))


def float_node(beam: Beam, case: WindowCase, opts: ik.IKOptions) -> tuple[ik.Node, ik._Problem]:
    gq, gp = wire(beam.goal)
    prob = float_problem(beam, gq, gp, opts)
    k0, t0 = case.values_q16[0]
    node = ik.Node(case.s, beam.n, case.m, prob, k0 / Q16, t0 / Q16, opts)
    ahead = [(kq / Q16, tq / Q16) for kq, tq in case.values_q16[1:]]
    node.on_suffix(ik.SuffixMsg(np.array(case.suffix_q) / Q30, np.array(case.suffix_p) / Q16,
                                ahead, math.inf, False, 0))
    return node, prob


def float_window(beam: Beam, case: WindowCase, opts: ik.IKOptions) -> WindowOutcome:
    node, _ = float_node(beam, case, as_float_opts(opts))
    if case.s == 0:
        msg = None
    else:
        handed = [(kq / Q16, tq / Q16) for kq, tq in case.values_q16[: case.m - 1]]
        msg = ik.PrefixMsg(np.array(case.prefix_q) / Q30, np.array(case.prefix_p) / Q16,
                           handed, 1)
    out, err, _ = node.on_prefix(msg)
    values = [(node.kappa, node.tau)]
    if out is None:
        return WindowOutcome(values, None, None, err)
    values += list(out.window)
    return WindowOutcome(values, list(out.quat), list(out.position), None)


@dataclass
class StepBound:
    """The float step's quantities at the start of the window solve and the bound."""

    theta_rad: float        # on every bend angle theta = kappa l [rad]
    tau_rad: float          # on every twist [rad]
    arithmetic_rad: float   # the part from the C's arithmetic (before the output rounding)
    start_error: float      # the float's weighted error norm at the start
    decided_by: float       # |cost change| of the float step over its cost: the accept test
    frozen_margin: float    # smallest |d theta| of an element at the limit (inf: none)
    limit_margin: float     # smallest distance of |theta| to (limit - slack) [rad]
    done_margin: float      # relative distance of the start's errors to the tolerances
    float_step: float = 0.0  # largest change of a value by the float step [rad]


def step_bound(beam: Beam, case: WindowCase, opts: ik.IKOptions) -> StepBound:
    """The bound of docs/fixed_point.md on one LM step of node s's window, from the float
    problem at the C's inputs: the C's errors in e and J (from the formats and the
    kinematics' bounds) through the DLS step's sensitivity, the Cholesky's rounding, the
    max_step scaling and the Q16.16 rounding of the result."""
    opts = as_float_opts(opts)
    node, prob = float_node(beam, case, opts)
    length = prob.length
    prefix = unwire(case.prefix_q, case.prefix_p) if case.s else np.eye(4)
    k = np.array([v[0] / Q16 for v in case.values_q16])
    t = np.array([v[1] / Q16 for v in case.values_q16])
    theta = k * length
    local = kin.element_transforms(k, t, length)
    frames = [prefix]
    for tr in local:
        frames.append(frames[-1] @ tr)
    tip = frames[-1] @ node.suffix
    e = prob.scaled_error(tip)
    js = prob.scaled_jacobian(kin.jacobian_from_frames(k, t, length, np.array(frames), tip))
    lam = opts.damping
    full_dq = ik.dls_step(js, e, lam)
    js = js * _active_columns(prob, js, e, lam, theta)  # the frozen columns are zero
    a = js @ js.T + lam * lam * np.eye(js.shape[0])
    y = np.linalg.solve(a, e)
    dq = js.T @ y
    rows, cols = js.shape
    beam_m = prob.beam_length
    # The C's error in the tip position [m]: the decoded prefix rotation turns the window
    # and the suffix (lever |p_tip - p_prefix|), the suffix's rotation its position, each
    # element adds its own.
    lever = float(np.linalg.norm(tip[:3, 3] - prefix[:3, 3]))
    dp = EPS_ROT * lever + len(k) * (2 * 1.8e-8 * length + 2.0**-32)
    q28 = 2.0**-28
    # in the float's scale (position rows W / L, damping lambda): the C's values are the
    # float's divided by W (docs/fixed_point.md), so its Q4.28 roundings count W times
    eps_e = W * dp / beam_m + EPS_ROT + W * q28  # per component
    eps_j = W * (dp + EPS_ROT * lever) / beam_m + EPS_ROT + W * 2 * q28  # per entry
    # First order, componentwise: dq = J^T y, y = A^-1 e, A = J J^T + lambda^2 I, so
    # d dq / d e = J^T A^-1 and d dq / d J_ij = E_ji y - J^T A^-1 (E_ij J^T + J E_ji) y;
    # each input error at its bound, every sign the worst (|.| summed).
    a_inv = np.linalg.inv(a)
    jt_ainv = js.T @ a_inv
    d_inputs = float(np.max(np.abs(jt_ainv).sum(axis=1))) * eps_e
    d_j = np.zeros(cols)
    for i in range(rows):
        for j in range(cols):
            col = np.zeros(cols)
            col[j] = y[i]
            # (E_ij J^T + J E_ji) y = e_i (J y)_j... written out:
            v = np.zeros(rows)
            v[i] += float(js[:, j] @ y)   # E_ij J^T y: row i gets (J^T y)_j = dq_j
            v += js[:, j] * y[i]          # J E_ji y: column j of J times y_i
            d_j += np.abs(col - jt_ainv @ v)
    d_inputs += float(np.max(d_j)) * eps_j
    # Cholesky of A block-normalised to a largest diagonal in [1/2, 1), in Q2.30: each
    # factor entry (|L_ij| <= 1) carries its rounding 2^-30 and the pivot reciprocal's
    # 1.4e-9 relative, 2.4e-9; an entry of L L^T sums r products, so the backward error is
    # 2 r 2.4e-9 of the normalised A, 2 r 4.8e-9 max|A| (< 3 r 2^-29 max|A|); y moves by
    # A^-1 dA y. J^T y rounds each of r products in Q28.
    # A itself is formed in Q32 (rm_ik_window.c a_entry_q32: J J^T rounded from Q56), half an LSB
    # an entry, W^2 2^-33 in the float's scale: with a small lambda and an error that J
    # cannot reduce (more rows than columns), y is large and this is not negligible.
    d_a = 3.0 * rows * 2.0**-29 * float(np.max(np.abs(a))) + W * W * 2.0**-33
    d_solve = float(np.max(np.abs(jt_ainv).sum(axis=1))) * d_a * float(np.sum(np.abs(y)))
    d_solve += rows * q28
    d_dq = d_inputs + d_solve
    biggest = float(np.max(np.abs(dq))) if dq.size else 0.0
    # the max_step scaling f = max_step / biggest is Lipschitz: f dq moves by <= 2 f d_dq
    scale = min(1.0, prob.max_step / biggest) if biggest > 0 else 1.0
    arith = min(2.0 * prob.max_step, 2.0 * scale * d_dq) + 4 * q28
    # The result: kappa = theta / l rounded to Q16.16 (half an LSB, l 2^-17 in theta, and
    # the reciprocal's 2e-9 relative), tau rounded to Q16.16 (2^-17 rad).
    theta_b = arith + length * 2.0**-17 + 2e-9 * prob.theta_max
    tau_b = arith + 2.0**-17
    new_theta, new_tau = ik._constrained_step(prob, js, e, lam, theta, t)
    float_step = float(max(np.max(np.abs(new_theta - theta)), np.max(np.abs(new_tau - t))))
    frozen = [abs(d) for d, th in zip(ik._theta_tau(full_dq, prob.planar)[0], theta,
                                      strict=True)
              if abs(th) >= prob.theta_max - prob.limit_slack]
    limit_margin = float(np.min(np.abs(np.abs(theta) - (prob.theta_max - prob.limit_slack))))
    new_cost = _window_cost(prob, prefix, node.suffix, new_theta, t, length, dq, js, e, lam,
                            theta)
    cost = float(e @ e)
    dpos, dw = kin.pose_error(tip, prob.goal)
    if prob.planar:
        ee = kin.twist_error(tip, prob.goal)
        dpos, dw = float(math.hypot(ee[0], ee[2])), abs(float(ee[4]))
    margins = [abs(dpos - prob.pos_tol) / prob.pos_tol]
    if not prob.position_only:
        margins.append(abs(dw - prob.ori_tol) / prob.ori_tol)
    return StepBound(theta_b, tau_b, arith, math.sqrt(cost),
                     abs(new_cost - cost) / max(cost, 1e-300),
                     min(frozen) if frozen else math.inf, limit_margin, min(margins),
                     float_step)


def _active_columns(prob: ik._Problem, js: np.ndarray, e: np.ndarray, lam: float,
                    theta: np.ndarray) -> np.ndarray:
    """1 for the columns ik._constrained_step keeps, 0 for the bends it freezes."""
    limit = prob.theta_max
    at_limit = np.abs(theta) >= limit - prob.limit_slack
    active = np.ones(js.shape[1], dtype=bool)
    kappa_cols = np.arange(js.shape[1]) if prob.planar else np.arange(0, js.shape[1], 2)
    for _ in range(theta.shape[0] + 1):
        dq = np.zeros(js.shape[1])
        dq[active] = ik.dls_step(js[:, active], e, lam)
        d_theta, _ = ik._theta_tau(dq, prob.planar)
        pushing = at_limit & (d_theta != 0.0) & (np.sign(d_theta) == np.sign(theta))
        if not np.any(pushing):
            break
        active[kappa_cols[pushing]] = False
    return active.astype(float)


def _window_cost(prob: ik._Problem, prefix: np.ndarray, suffix: np.ndarray,
                 new_theta: np.ndarray, t: np.ndarray, length: float, dq: np.ndarray,
                 js: np.ndarray, e: np.ndarray, lam: float, theta: np.ndarray) -> float:
    """The cost of the float's trial step (what its accept test compares)."""
    _, new_tau = ik._constrained_step(prob, js, e, lam, theta, t)
    local = kin.element_transforms(new_theta / length, new_tau, length)
    f = prefix
    for tr in local:
        f = f @ tr
    return prob.cost(f @ suffix)


def clear_of_thresholds(bound: StepBound) -> bool:
    """Whether the float's own decisions sit more than the C's error away from every
    threshold (accept or reject the step, freeze an element at the limit or not, done or
    not): there both take the same branch and the bound applies; elsewhere they may take
    different branches and the bound says nothing."""
    rel_cost = 4.0 * bound.arithmetic_rad + 1e-9
    # (a float step of exactly zero, every bend frozen at the limit and the twists without
    # a gradient, leaves nothing to decide: the C's step is then within B of zero)
    return ((bound.decided_by > rel_cost or bound.float_step == 0.0)
            and bound.frozen_margin > 2.0 * bound.arithmetic_rad
            and bound.limit_margin > 2.0**-26
            and bound.done_margin > 1e-4)


# The wire's resolution on a pose a node sends after its arithmetic (docs/fixed_point.md,
# "The messages"): per rotation entry the quaternion's four roundings (two products an
# entry) and the decode's and the element's arithmetic; per position coordinate half a
# Q16.16 LSB, the decoded rotation's error on the lever and the element's arithmetic.
def wire_rotation_bound() -> float:
    return 8 * 2.0**-31 + EPS_ENTRY + 2e-8


def wire_position_bound(lever: float, length: float) -> float:
    return 2.0**-17 + EPS_ENTRY * lever + 3e-8 * length + 1e-9


def pose_distance(got: np.ndarray, want: np.ndarray) -> tuple[float, float]:
    """(largest rotation entry difference, largest position coordinate difference)."""
    return (float(np.max(np.abs(got[:3, :3] - want[:3, :3]))),
            float(np.max(np.abs(got[:3, 3] - want[:3, 3]))))


# ------------------------------------------------------------- one sweep, teacher-forced


@dataclass
class SweepWindow:
    """Node s's forward step in the chain's sweep: the inputs it had at that moment (its
    own value and the values ahead from the suffix message it last received, the values
    and the prefix pose of the message from s - 1, as the C decodes them), what it did."""

    case: WindowCase
    solved: bool               # s <= n - m: a window solve; else it commits a handed value
    outcome: WindowOutcome     # the chain's node s (values, the message on or the tip error)
    tip_error_q24: int | None  # at the tip: the Q8.24 error it reports
    tip_done: bool | None


@dataclass
class SuffixHop:
    """Node j's backward message to j - 1: the state it was made from and the message."""

    j: int
    own_q16: tuple[int, int]
    received: tuple[list[int], list[int], list[tuple[int, int]]] | None  # from j + 1
    quat_q30: list[int]
    position_q16: list[int]
    ahead_q16: list[tuple[int, int]]
    error_q24: int
    done: int
    sweep: int


@dataclass
class SweepTrace:
    windows: list[SweepWindow]
    suffixes: list[SuffixHop]    # the first (distributing) backward pass, then the sweep's
    sent_error_q24: int          # what the sweep's backward pass relayed
    sent_done: int


IDENTITY_WIRE = ([1 << 30, 0, 0, 0], [0, 0, 0])


def c_sweep(beam: Beam, opts: ik.IKOptions, sweeps: int = 1) -> SweepTrace:
    """The chain of n rm_ik nodes run for ``sweeps`` sweeps from the beam's values, as
    rm_ik_chain_solve runs it (the goal, a backward pass that only distributes suffixes,
    then forward and backward passes), every message recorded: each node's state at the
    moment it steps is what the float reference is re-synchronised to."""
    from robomat.firmware import kinematics as fk

    mod = lib()
    ffi, c = mod.ffi, mod.lib
    n, m = beam.n, beam.window
    size = c.rm_ik_node_size()
    buf = ffi.new("uint8_t[]", size * n)
    nodes = ffi.cast("rm_ik_node_t *", buf)
    copts = fk._options(opts, ffi, c)
    pair = ffi.new("rm_ik_pair_t *")
    goal = ffi.new("rm_ik_goal_msg_t *")
    gq, gp = wire(beam.goal)
    goal.quat_q30[0:4] = gq
    goal.position_q16[0:3] = gp
    goal.flags = goal_flags(beam)
    for i in range(n):
        pair.kappa_q16, pair.tau_q16 = beam.kappa_q16[i], beam.tau_q16[i]
        node = c.rm_ik_node_at(nodes, i)
        assert c.rm_ik_node_init(node, i, n, m, beam.length_q30, pair[0], copts) == 0
        assert c.rm_ik_set_goal(node, goal) == 0

    def value(i: int) -> tuple[int, int]:
        v = c.rm_ik_node_value(c.rm_ik_node_at(nodes, i))
        return int(v.kappa_q16), int(v.tau_q16)

    received: list[tuple[list[int], list[int], list[tuple[int, int]]] | None] = [None] * n
    hops: list[SuffixHop] = []
    smsg = ffi.new("rm_ik_suffix_msg_t *")

    def backward(error_q24: int, done: int, sweep: int) -> None:
        for j in range(n - 1, 0, -1):
            c.rm_ik_make_suffix(c.rm_ik_node_at(nodes, j), error_q24, done, sweep, smsg)
            q = [int(smsg.quat_q30[i]) for i in range(4)]
            p = [int(smsg.position_q16[i]) for i in range(3)]
            ahead = [(int(smsg.ahead[i].kappa_q16), int(smsg.ahead[i].tau_q16))
                     for i in range(smsg.ahead_count)]
            hops.append(SuffixHop(j, value(j), received[j], q, p, ahead, int(smsg.error_q24),
                                  int(smsg.done), int(smsg.sweep)))
            assert c.rm_ik_on_suffix(c.rm_ik_node_at(nodes, j - 1), smsg) == 0
            received[j - 1] = (q, p, ahead)

    backward(c.RM_IK_ERROR_UNMEASURED, 0, 0)
    windows: list[SweepWindow] = []
    err = ffi.new("uint32_t *")
    done_p = ffi.new("uint8_t *")
    msgs = [ffi.new("rm_ik_prefix_msg_t *"), ffi.new("rm_ik_prefix_msg_t *")]
    tip_error = tip_done = 0
    for sweep in range(1, sweeps + 1):
        msg_in = ffi.NULL
        prefix_q, prefix_p = IDENTITY_WIRE
        handed: list[tuple[int, int]] = []
        for i in range(n):
            sq, sp, ahead = received[i] or (*IDENTITY_WIRE, [])
            values = [value(i)] + list(ahead)
            values[: len(handed)] = handed
            case = WindowCase(i, m, list(prefix_q), list(prefix_p), list(sq), list(sp),
                              values)
            out = msgs[i % 2]
            if msg_in != ffi.NULL:
                msg_in.sweep = sweep
            rc = c.rm_ik_on_prefix(c.rm_ik_node_at(nodes, i), msg_in, out, err, done_p)
            assert rc in (0, 1), rc
            kq, tq = value(i)
            vals = [(kq / Q16, tq / Q16)]
            if rc == 0:
                tip_error, tip_done = int(err[0]), int(done_p[0])
                outcome = WindowOutcome(vals, None, None, tip_error / Q24)
                windows.append(SweepWindow(case, i + m <= n, outcome, tip_error,
                                           bool(tip_done)))
                break
            prefix_q = [int(out.quat_q30[k]) for k in range(4)]
            prefix_p = [int(out.position_q16[k]) for k in range(3)]
            handed = [(int(out.window[k].kappa_q16), int(out.window[k].tau_q16))
                      for k in range(out.window_count)]
            vals += [(a / Q16, b / Q16) for a, b in handed]
            outcome = WindowOutcome(vals, [v / Q30 for v in prefix_q],
                                    [v / Q16 for v in prefix_p], None)
            windows.append(SweepWindow(case, i + m <= n, outcome, None, None))
            msg_in = out
        backward(tip_error, tip_done, sweep)
    return SweepTrace(windows, hops, tip_error, tip_done)


def float_suffix(beam: Beam, hop: SuffixHop, opts: ik.IKOptions) -> ik.SuffixMsg:
    """The float node j's backward message from the C node's state (its value, the
    message it received as decoded)."""
    gq, gp = wire(beam.goal)
    prob = float_problem(beam, gq, gp, opts)
    kq, tq = hop.own_q16
    node = ik.Node(hop.j, beam.n, beam.window, prob, kq / Q16, tq / Q16, opts)
    if hop.received is not None:
        q, p, ahead = hop.received
        node.on_suffix(ik.SuffixMsg(np.array(q) / Q30, np.array(p) / Q16,
                                    [(a / Q16, b / Q16) for a, b in ahead], math.inf,
                                    False, 0))
    return node.make_suffix(0.0, False, 0)


def tip_error_bound(beam: Beam, opts: ik.IKOptions, error: float) -> float:
    """How far the tip's reported error (Q8.24) may be from the float error of the same
    tip (the decoded prefix, the committed value): the C's error e per component as in
    step_bound, with the lever of one element, over the r rows, the Q8.24 rounding and
    the square root's few 1e-10 relative (rm_ik.c error_q24)."""
    gq, gp = wire(beam.goal)
    prob = float_problem(beam, gq, gp, opts)
    length = beam.length
    dp = EPS_ROT * length + 2 * 1.8e-8 * length + 2.0**-32
    eps_e = W * dp / prob.beam_length + EPS_ROT + W * 2.0**-28
    return math.sqrt(len(prob.rows)) * eps_e + 2.0**-24 + 1e-9 * error


def float_tip_error(beam: Beam, case: WindowCase, value: tuple[float, float],
                    opts: ik.IKOptions) -> float:
    gq, gp = wire(beam.goal)
    prob = float_problem(beam, gq, gp, opts)
    prefix = unwire(case.prefix_q, case.prefix_p) if case.s else np.eye(4)
    return math.sqrt(prob.cost(prefix @ kin.element_transform(value[0], value[1],
                                                              beam.length)))
