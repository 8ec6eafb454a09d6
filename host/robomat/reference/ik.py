"""Float reference inverse kinematics: centralized damped least squares and the
distributed window method of DESIGN.md, written as explicit per-node steps and messages.

Both methods minimise the same scaled error. Unknowns are bend angles ``theta = kappa * l``
[rad] and twists ``tau`` [rad]; position rows are divided by ``L / POSITION_WEIGHT`` with
the beam length ``L = n * l``, so that a tip error of a tenth of the beam weighs like one
radian (see POSITION_WEIGHT for why). The scalar cost is ``|10 dp / L|^2 + |dw|^2``
(position rows only when ``position_only``; in planar
mode only x, z and the rotation about y).

The distributed method (the protocol the firmware implements, message for message):

* **goal**: the base node receives the goal and forwards it toward the tip (n - 1 messages).
  When every element starts straight (kappa = tau = 0, the goal's straight-start flag),
  every node already knows what the first backward pass would bring (:meth:`Node.straight_start`):
  that pass is skipped and the first forward pass follows the goal down the chain.
* **backward pass** (tip -> base): node j sends node j-1 ``SuffixMsg(suffix = T_{j+m-1} ...
  T_{n-1}, ahead = q_j .. q_{j+m-2}, error, done)``. Node j-1 keeps the suffix beyond its window
  and the values of the m-1 elements ahead of it. The tip node starts it after every
  forward pass with the tip error (the norm of the scaled error) and whether it met the goal.
* **forward pass** (base -> tip): node s receives ``PrefixMsg(prefix = T_0 ... T_{s-1},
  window = q_s .. q_{s+m-2})``, the window values as the previous window left them. If
  s <= n - m it owns the window s .. s+m-1: it solves the 2m-DOF damped least-squares
  problem for the tip with prefix and suffix fixed (at most ``local_iterations`` steps),
  commits its own q_s and sends ``PrefixMsg(prefix @ T_s, q_{s+1} .. q_{s+m-1})`` on.
  Nodes past the last window only commit the value handed to them.
* Every node notes the tip error the backward pass carries (the tip notes the one it
  measures): no 1e-4 relative progress on the best error over ``stall_sweeps`` sweeps is a
  stall. A stall is escaped (see :data:`MAX_ESCAPES`): every node mirrors its bends at its
  next forward step. The base node decides after each backward pass: converged, out of
  sweeps, or a stall with no escape left (local minimum); else it starts the next forward
  pass. A sweep is one forward and one backward pass: 2 (n - 1) messages.

Each node does at most one window solve per sweep and keeps a constant amount of state:
its own q, m-1 values ahead, one suffix pose, the goal. Poses travel as a unit quaternion
and a position (the firmware's wire format), which also re-orthonormalises at every hop.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .. import facts
from . import fastik
from . import kinematics as kin
from .ik_problem import (
    DAMPING_MAX,
    DAMPING_MIN,
    METHODS,
    PAIR_BYTES,
    POSE_BYTES,
    POSITION_WEIGHT,
    PROGRESS_RELATIVE,
    STATUSES,
    WINDOW_DAMPING_MAX,
    IKOptions,
    IKResult,
    _constrained_step,
    _finish,
    _Problem,
    _problem,
    _theta_tau,
    _validate,
    dls_step,
    goal_message_bytes,
    prefix_message_bytes,
    starts_straight,
    suffix_message_bytes,
    validate_goal,
    wrap_angle,
)
from .ik_problem import _finite as _finite
from .ik_problem import _off_plane as _off_plane
from .ik_symmetric import MIRROR, solve_symmetric
from .kinematics import FloatArray

#: Stall escapes per solve. A stall (``stall_iterations`` iterations or sweeps without
#: PROGRESS_RELATIVE progress on the best error, the goal not met) while the goal is within
#: reach (|p*| <= n l) mirrors the bends, theta -> -theta for every element (the beam turned
#: by pi about the base axis: T(-kappa, tau) = Rz(pi) T(kappa, tau) Rz(-pi)), and restarts
#: the progress bookkeeping; a stall with no escape left is a local minimum. Why a mirror:
#: the orientation error is the rotation log, the shortest turn to the goal, so a goal that
#: needs more than pi of bending (configuration d at n = 10 curls 5 rad) pulls a straight
#: beam the short way round into the bend limit on the wrong side, a constrained minimum no
#: damping leaves; the mirror puts every element on the other side at once. Deterministic
#: and the same in the float methods and the firmware (exact in fixed point: negations).
#: From the straight start it rescued configuration d at n = 10 (both methods) and 3 of 200
#: random reachable goals (distributed); a second escape was needed once in those 200.
MAX_ESCAPES = 2


# ------------------------------------------------------------------------------ centralized


def _solve_centralized(prob: _Problem, kappa: FloatArray, tau: FloatArray, length: float,
                       max_iterations: int, stall: int, generic: bool,
                       ) -> tuple[FloatArray, FloatArray, bool, bool, int, int, list[float]]:
    """Levenberg-Marquardt on all 2n DOF with the 6x6 DLS form (O(n) per iteration).

    ``generic`` swaps in a finite-difference Jacobian and a full SVD pseudoinverse: the
    textbook solver whose growth curve the paper reports, kept as a separate method.
    A stall is escaped like the distributed method's (MAX_ESCAPES mirrors of the bends);
    a solve that ends without converging returns the best pose of all its escapes.
    Returns (kappa, tau, converged, stalled, iterations, escapes, history).
    """
    theta = kappa * length
    damping = 0.05
    f = kin.frames(theta / length, tau, length)
    tip = f[-1]
    cost = prob.cost(tip)
    history = [math.sqrt(cost)]
    best_cost, best_at = cost, 0
    kept = (cost, theta, tau)  # the best pose over all escapes
    converged = prob.done(tip)
    stalled = False
    iterations = escapes = 0
    while not converged and iterations < max_iterations:
        iterations += 1
        if generic:
            js = _fd_jacobian(prob, theta / length, tau, length)
        else:
            js = prob.scaled_jacobian(kin.jacobian_from_frames(theta / length, tau, length,
                                                               f, tip))
        e = prob.scaled_error(tip)
        if generic:
            new_theta, new_tau = _pinv_step(prob, js, e, theta, tau)
        else:
            new_theta, new_tau = _constrained_step(prob, js, e, damping, theta, tau)
        new_f = kin.frames(new_theta / length, new_tau, length)
        new_cost = prob.cost(new_f[-1])
        if new_cost < cost:
            theta, tau, f, tip, cost = new_theta, new_tau, new_f, new_f[-1], new_cost
            damping = max(damping * 0.5, DAMPING_MIN)
            converged = prob.done(tip)
        else:
            damping *= 4.0
        history.append(math.sqrt(cost))
        if cost < best_cost * (1.0 - PROGRESS_RELATIVE):
            best_cost, best_at = cost, iterations
        if cost < kept[0]:
            kept = (cost, theta, tau)
        if not converged and (damping > DAMPING_MAX or iterations - best_at >= stall):
            if escapes < MAX_ESCAPES and prob.within_reach and not generic:
                # The stall escape (MAX_ESCAPES): mirror every bend, start afresh.
                escapes += 1
                theta = -theta
                f = kin.frames(theta / length, tau, length)
                tip, cost, damping = f[-1], prob.cost(f[-1]), 0.05
                best_cost, best_at = cost, iterations
                converged = prob.done(tip)
                continue
            stalled = True
            break
    if not converged and kept[0] < cost:
        theta, tau = kept[1], kept[2]
    return theta / length, wrap_angle(tau), converged, stalled, iterations, escapes, history


def _fd_jacobian(prob: _Problem, kappa: FloatArray, tau: FloatArray,
                 length: float) -> FloatArray:
    """Forward-difference Jacobian in the scaled variables (2n + 1 FK evaluations)."""
    h = 1e-7
    base = kin.tip_pose(kappa, tau, length)
    cols = []
    n = kappa.shape[0]
    for i in range(n):
        for which in (0, 1):
            if which == 1 and prob.planar:
                continue
            k, t = kappa.copy(), tau.copy()
            if which == 0:
                k[i] += h / length
            else:
                t[i] += h
            tip = kin.tip_pose(k, t, length)
            col = np.empty(6)
            col[:3] = (tip[:3, 3] - base[:3, 3]) / (h * prob.position_scale_m)
            col[3:] = kin.rotation_log(tip[:3, :3] @ base[:3, :3].T) / h
            cols.append(col[list(prob.rows)])
    return np.array(cols).T


def _pinv_step(prob: _Problem, js: FloatArray, e: FloatArray, theta: FloatArray,
               tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    dq = np.linalg.pinv(js, rcond=1e-6) @ e
    biggest = float(np.max(np.abs(dq)))
    if biggest > prob.max_step:
        dq *= prob.max_step / biggest
    d_theta, d_tau = _theta_tau(dq, prob.planar)
    return np.clip(theta + d_theta, -prob.theta_max, prob.theta_max), tau + d_tau


# ------------------------------------------------------------------------------ distributed


def pose_to_wire(p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(unit quaternion w, x, y, z with w >= 0; position) of a pose: the wire form.

    Shepperd's method: start from the largest of w, x, y, z (no sign ambiguity near half
    turns, where the skew terms vanish); the firmware does the same.
    """
    r = p[:3, :3]
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = (trace, r[0, 0], r[1, 1], r[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        w = 0.5 * math.sqrt(max(0.0, 1.0 + trace))
        f = 0.25 / w
        q = np.array([w, (r[2, 1] - r[1, 2]) * f, (r[0, 2] - r[2, 0]) * f,
                      (r[1, 0] - r[0, 1]) * f])
    elif k == 1:
        x = 0.5 * math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2]))
        f = 0.25 / x
        q = np.array([(r[2, 1] - r[1, 2]) * f, x, (r[0, 1] + r[1, 0]) * f,
                      (r[0, 2] + r[2, 0]) * f])
    elif k == 2:
        y = 0.5 * math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2]))
        f = 0.25 / y
        q = np.array([(r[0, 2] - r[2, 0]) * f, (r[0, 1] + r[1, 0]) * f, y,
                      (r[1, 2] + r[2, 1]) * f])
    else:
        z = 0.5 * math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2]))
        f = 0.25 / z
        q = np.array([(r[1, 0] - r[0, 1]) * f, (r[0, 2] + r[2, 0]) * f,
                      (r[1, 2] + r[2, 1]) * f, z])
    if q[0] < 0.0:
        q = -q
    return q / np.linalg.norm(q), p[:3, 3].copy()


def pose_from_wire(quat: FloatArray, position: FloatArray) -> FloatArray:
    """Pose from the wire form; the quaternion is normalised first (re-orthonormalises)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    out[:3, 3] = position
    return out


@dataclass
class PrefixMsg:
    """Forward pass, node s-1 -> s: pose of the chain before s, and the window values."""

    quat: FloatArray
    position: FloatArray
    window: list[tuple[float, float]]  # (kappa, tau) of q_s .. q_{s+m-2}
    sweep: int


@dataclass
class SuffixMsg:
    """Backward pass, node j -> j-1: pose of the chain beyond j-1's window, values ahead."""

    quat: FloatArray
    position: FloatArray
    ahead: list[tuple[float, float]]   # (kappa, tau) of q_j .. q_{j+m-2}
    error: float                       # scaled tip error norm sqrt(cost) after the last forward
    done: bool                         # the tip met the goal within tolerance
    sweep: int


class Node:
    """One element's share of the distributed IK: constant state, three handlers.

    State: own (kappa, tau); ``ahead`` = values of the next m-1 elements; ``suffix`` = pose of
    the elements beyond this node's window; the goal (as a problem); counters; the progress
    bookkeeping of the stall rule (every node keeps the same from the errors it sees, so all
    agree on a stall and its escape without a message of its own).
    """

    def __init__(self, index: int, n: int, window: int, prob: _Problem, kappa: float,
                 tau: float, opts: IKOptions, stall: int = facts.IK_DEFAULT_STALL_SWEEPS) -> None:
        self.index = index
        self.n = n
        self.window = window
        self.prob = prob
        self.opts = opts
        self.kappa = kappa
        self.tau = tau
        self.ahead: list[tuple[float, float]] = []
        self.suffix = np.eye(4)
        self.local_solves = 0
        self.stall = stall
        self.passes = 0
        self.noted_at = 0
        self.best_error = math.inf  # nothing measured yet
        self.best_at = 0
        self.escapes = 0
        self.mirror_pending = False
        self.stalled = False  # a stall with no escape left: the base stops (local minimum)

    def note_error(self, error: float, done: bool, sweep: int) -> None:
        """The stall rule on the tip error after sweep ``sweep`` (a later one than the last
        noted; sweep 0 measured nothing): no PROGRESS_RELATIVE
        progress on the best error for ``stall`` sweeps, the goal not met, is a stall; it
        arms an escape (MAX_ESCAPES, the goal within reach) or marks the solve stalled. The
        first measured error is the first best (no node measures the start)."""
        if sweep <= self.noted_at:  # sweep 0 measured nothing; an older sweep, nothing new
            return
        self.noted_at = sweep
        if error < self.best_error * (1.0 - PROGRESS_RELATIVE):
            self.best_error, self.best_at = error, sweep
        if done or sweep - self.best_at < self.stall:
            return
        if self.escapes < MAX_ESCAPES and self.prob.within_reach:
            self.escapes += 1
            self.mirror_pending = True
            self.best_error, self.best_at = math.inf, sweep
        else:
            self.stalled = True

    def straight_start(self) -> None:
        """What the first backward pass brings when every element starts straight: values
        ahead 0, and the suffix beyond the window the straight chain of the elements after
        it (a translation along z; rm_ik's straight_suffix in the firmware)."""
        after = self.n - 1 - self.index
        self.ahead = [(0.0, 0.0)] * min(self.window - 1, after)
        self.suffix = np.eye(4)
        self.suffix[2, 3] = max(0, after - (self.window - 1)) * self.prob.length

    def _mirror(self) -> None:
        """The escape: every bend negated, this node's own and the ones ahead, and the suffix
        turned to match (D S D with D = Rz(pi) = diag(-1, -1, 1)). The values handed on by
        the prefix are already mirrored by the node before."""
        self.kappa = -self.kappa
        self.ahead = [(-k, t) for k, t in self.ahead]
        self.suffix = MIRROR @ self.suffix @ MIRROR
        self.mirror_pending = False

    # The tip starts the backward pass; every other node relays it.
    def make_suffix(self, error: float, done: bool, sweep: int) -> SuffixMsg:
        """Backward message this node sends toward the base (node index - 1)."""
        m = self.window
        values = [(self.kappa, self.tau)] + self.ahead
        # Suffix for node j-1 = T_{j+m-1} @ (this node's suffix), when element j+m-1 exists.
        suffix = self.suffix
        if len(values) == m:
            k, t = values[m - 1]
            suffix = kin.element_transform(k, t, self.prob.length) @ suffix
        quat, pos = pose_to_wire(suffix)
        return SuffixMsg(quat, pos, values[: m - 1], error, done, sweep)

    def on_suffix(self, msg: SuffixMsg) -> None:
        """Keep what the backward message says about the chain ahead; note its error."""
        self.suffix = pose_from_wire(msg.quat, msg.position)
        self.ahead = list(msg.ahead)
        self.note_error(msg.error, msg.done, msg.sweep)

    def on_prefix(self, msg: PrefixMsg | None) -> tuple[PrefixMsg | None, float, bool]:
        """Forward step. Returns (message to the tip, or None at the tip; and at the tip the
        tip cost and whether the goal is met, which the backward pass carries to the base)."""
        m, length = self.window, self.prob.length
        prefix = np.eye(4) if msg is None else pose_from_wire(msg.quat, msg.position)
        if msg is None:  # the base counts its forward passes: the sweep number
            self.passes += 1
        sweep = self.passes if msg is None else msg.sweep
        if self.mirror_pending:
            self._mirror()
        values = [(self.kappa, self.tau)] + self.ahead
        if msg is not None:
            handed = list(msg.window)
            values[: len(handed)] = handed
        if self.index <= self.n - m:
            values = self._solve_window(prefix, values)
            self.local_solves += 1
        self.kappa, self.tau = values[0]
        new_prefix = prefix @ kin.element_transform(self.kappa, self.tau, length)
        if self.index == self.n - 1:
            error, done = math.sqrt(self.prob.cost(new_prefix)), self.prob.done(new_prefix)
            self.note_error(error, done, sweep)
            return None, error, done
        quat, pos = pose_to_wire(new_prefix)
        return PrefixMsg(quat, pos, values[1:m], sweep), 0.0, False

    def _solve_window(self, prefix: FloatArray,
                      values: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """At most local_iterations LM steps on the window's 2m DOF, prefix/suffix fixed."""
        prob, length = self.prob, self.prob.length
        k = np.array([v[0] for v in values])
        t = np.array([v[1] for v in values])
        theta = k * length

        def evaluate(theta_: FloatArray, tau_: FloatArray) -> tuple[FloatArray, FloatArray]:
            local = kin.element_transforms(theta_ / length, tau_, length)
            fr = np.empty((len(values) + 1, 4, 4))
            fr[0] = prefix
            for i in range(len(values)):
                fr[i + 1] = fr[i] @ local[i]
            return fr, fr[-1] @ self.suffix

        fr, tip = evaluate(theta, t)
        cost = prob.cost(tip)
        damping = self.opts.damping
        for _ in range(self.opts.local_iterations):
            if prob.done(tip):
                break
            jac = kin.jacobian_from_frames(theta / length, t, length, fr, tip)
            js = prob.scaled_jacobian(jac)
            new_theta, new_tau = _constrained_step(prob, js, prob.scaled_error(tip), damping,
                                                   theta, t)
            new_fr, new_tip = evaluate(new_theta, new_tau)
            new_cost = prob.cost(new_tip)
            if new_cost < cost:
                theta, t, fr, tip, cost = new_theta, new_tau, new_fr, new_tip, new_cost
                damping = max(damping * 0.5, DAMPING_MIN)
            else:
                damping = min(damping * 4.0, WINDOW_DAMPING_MAX)
        t = wrap_angle(t)
        return [(float(a / length), float(b)) for a, b in zip(theta, t, strict=True)]


def first_pass(nodes: list[Node], kappa: FloatArray, tau: FloatArray) -> bool:
    """Before its first forward step every node needs the suffix beyond its window and the
    values ahead. From straight each one knows them (:meth:`Node.straight_start`, the
    goal's straight-start flag, docs/node.md); else the tip starts a backward pass that only
    distributes them (nothing is measured yet, so at least one forward pass runs: a window
    already at the goal takes no step). True when that pass ran (n - 1 messages)."""
    if starts_straight(kappa, tau):
        for node in nodes:
            node.straight_start()
        return False
    for j in range(len(nodes) - 1, 0, -1):
        nodes[j - 1].on_suffix(nodes[j].make_suffix(math.inf, False, 0))
    return True


def _solve_distributed(prob: _Problem, kappa: FloatArray, tau: FloatArray, window: int,
                       opts: IKOptions, max_sweeps: int, stall: int,
                       ) -> tuple[FloatArray, FloatArray, bool, bool, int, int, int, int,
                                  int, list[float]]:
    n = kappa.shape[0]
    nodes = [Node(i, n, window, prob, float(kappa[i]), float(tau[i]), opts, stall)
             for i in range(n)]
    messages = 0
    nbytes = 0
    # Goal broadcast, base -> tip.
    messages += n - 1
    nbytes += (n - 1) * goal_message_bytes()
    suffix_bytes = suffix_message_bytes(window)
    prefix_bytes = prefix_message_bytes(window)

    def backward(error: float, done: bool, sweep: int) -> None:
        nonlocal messages, nbytes
        for j in range(n - 1, 0, -1):
            nodes[j - 1].on_suffix(nodes[j].make_suffix(error, done, sweep))
        messages += n - 1
        nbytes += (n - 1) * suffix_bytes

    if first_pass(nodes, kappa, tau):
        messages += n - 1
        nbytes += (n - 1) * suffix_bytes
    error = math.sqrt(prob.cost(kin.tip_pose(kappa, tau, prob.length)))
    history = [error]
    converged = False
    stalled = False
    sweeps = 0
    while not converged and sweeps < max_sweeps:
        sweeps += 1
        msg: PrefixMsg | None = None
        tip_error, tip_done = 0.0, False
        for node in nodes:
            if msg is not None:
                msg.sweep = sweeps
            msg, tip_error, tip_done = node.on_prefix(msg)
        messages += n - 1
        nbytes += (n - 1) * prefix_bytes
        backward(tip_error, tip_done, sweeps)
        # The base node decides from what the backward pass carried: the tip's error and
        # flag, and its own stall bookkeeping (Node.note_error).
        error, converged = tip_error, tip_done
        history.append(error)
        if not converged and nodes[0].stalled:
            stalled = True
            break
    k_out = np.array([nd.kappa for nd in nodes])
    t_out = np.array([nd.tau for nd in nodes])
    local_solves = sum(nd.local_solves for nd in nodes)
    return (k_out, t_out, converged, stalled, sweeps, local_solves, messages, nbytes,
            nodes[0].escapes, history)


# ------------------------------------------------------------------------------- front door


def solve(goal: Any, n: int, length: float, method: str = "distributed",
          window: int = facts.IK_WINDOW_MAX,
          kappa0: Any = None, tau0: Any = None, planar: bool = False,
          position_only: bool = False, options: IKOptions | None = None,
          **overrides: Any) -> IKResult:
    """Solve the inverse kinematics of an n-element beam for a goal tip pose.

    ``goal`` is a 4x4 rigid transform in the base frame. ``method`` is ``"distributed"``
    (the window method, ``window`` elements at a time), ``"symmetric"`` (the same with the
    backward pass solving too, :mod:`robomat.reference.ik_symmetric`; what the firmware
    runs by default), ``"centralized"`` (DLS on all 2n DOF) or ``"generic"``
    (finite-difference Jacobian + pseudoinverse; slow on purpose).
    Start from ``kappa0``/``tau0`` (default straight). Keyword ``overrides`` set fields of
    :class:`IKOptions` (e.g. ``theta_max=0.4``). Raises ``ValueError`` on bad input; an
    unreachable goal returns the best configuration found, status ``"unreachable"``.
    """
    if method == "centralized":  # robomat.reference.fastik unless the options pick backend="numpy"
        fast = fastik.solve(goal, n, length, window, kappa0, tau0, planar, position_only,
                            options, overrides)
        if fast is not None:
            return fast
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    opts = options or IKOptions()
    unknown = set(overrides) - set(IKOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown IK option(s): {', '.join(sorted(unknown))}")
    opts = IKOptions(**{**asdict(opts), **overrides, "planar": planar,
                        "position_only": position_only})
    g, n, length, window, k, t = _validate(goal, n, length, window, kappa0, tau0, opts)
    prob = _problem(g, n, length, opts)
    start = time.perf_counter()
    messages = nbytes = 0
    if method in ("distributed", "symmetric"):
        max_sweeps = (opts.max_iterations if opts.max_iterations is not None
                      else facts.IK_DEFAULT_MAX_SWEEPS)
        stall = (opts.stall_iterations if opts.stall_iterations is not None
                 else facts.IK_DEFAULT_STALL_SWEEPS)
        schedule = _solve_distributed if method == "distributed" else solve_symmetric
        (k, t, converged, stalled, iterations, local_solves, messages, nbytes, escapes,
         history) = schedule(prob, k, t, window, opts, max_sweeps, stall)
    else:
        # 1000: near the bend limit (configurations d, e) LM creeps for 250-400 iterations
        # before it converges; an iteration costs O(n), and easy goals take 4-13.
        max_it = opts.max_iterations if opts.max_iterations is not None else 1000
        stall = opts.stall_iterations if opts.stall_iterations is not None else 30
        k, t, converged, stalled, iterations, escapes, history = _solve_centralized(
            prob, k, t, length, max_it, stall, generic=(method == "generic"))
        local_solves = iterations
    elapsed = time.perf_counter() - start
    converged, status, dp, dw = _finish(prob, k, t, converged, stalled, g, n, length)
    return IKResult(kappa=k, tau=t, converged=converged, status=status,
                    iterations=iterations, local_solves=local_solves, position_error_m=dp,
                    orientation_error_rad=dw, elapsed_s=elapsed, method=method, nodes=n,
                    length_m=length, messages=messages, bytes=nbytes, history=history,
                    escapes=escapes)


__all__ = [
    "MAX_ESCAPES", "pose_to_wire", "pose_from_wire", "PrefixMsg", "SuffixMsg", "Node", "solve",
    "METHODS", "STATUSES", "POSE_BYTES", "PAIR_BYTES", "goal_message_bytes",
    "prefix_message_bytes", "suffix_message_bytes", "IKOptions", "POSITION_WEIGHT", "DAMPING_MIN",
    "DAMPING_MAX", "PROGRESS_RELATIVE", "WINDOW_DAMPING_MAX", "IKResult", "validate_goal",
    "dls_step", "wrap_angle", "starts_straight", "first_pass",
]
