"""The harness of tests/test_fw_ik_props.py: one node's window solve and one whole sweep,
run by the fixed-point C (rm_ik through cffi) and by the float reference (robomat.ik.Node)
from the *same* inputs (the C's: Q16.16 values, the wire poses, the Q2.30 length), and the
error bound of docs/fixed_point.md ("How far the fixed-point step may be from the float
step") computed for each example from the formats and the float problem's conditioning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robomat import _native, ik
from robomat import kinematics as kin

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
    smsg = ffi.new("rm_ik_suffix_msg_t *")
    for i in range(4):
        smsg.quat_q30[i] = case.suffix_q[i]
    for i in range(3):
        smsg.position_q16[i] = case.suffix_p[i]
    ahead = case.values_q16[1:]
    smsg.ahead_count = len(ahead)
    for i, (kq, tq) in enumerate(ahead):
        smsg.ahead[i].kappa_q16, smsg.ahead[i].tau_q16 = kq, tq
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
    (lambda / W)^2 formed in Q32 as rm_ik.c's solve_window does (a truncating shift of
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
    # A itself is formed in Q32 (rm_ik.c a_entry_q32: J J^T rounded from Q56), half an LSB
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
