"""The float IK's common ground: its options and result, goal validation, and the scaled
problem both methods minimise (error, cost, Jacobian scaling, the damped step under the
bend limit). :mod:`robomat.reference.ik` holds the two methods and re-exports these names.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .. import facts
from . import kinematics as kin
from .kinematics import FloatArray

METHODS = ("distributed", "centralized", "generic", "symmetric")
STATUSES = ("converged", "max_iterations", "local_minimum", "unreachable")

#: Bytes of the logical messages of the distributed method (the payload of the wire
#: format in shared/protocol: pose = 4 x int32 quaternion + 3 x int32 position, a value
#: pair = 2 x int32, error = uint32 Q8.24, sweep = uint16). Frame overhead is counted by the
#: link layer, not here.
POSE_BYTES = 28
PAIR_BYTES = 8


def goal_message_bytes() -> int:
    return POSE_BYTES + 1  # pose + flags (planar, position-only)


def prefix_message_bytes(window: int) -> int:
    return POSE_BYTES + PAIR_BYTES * (window - 1) + 2 + 1  # + sweep + count


def suffix_message_bytes(window: int) -> int:
    return POSE_BYTES + PAIR_BYTES * (window - 1) + 4 + 2 + 1 + 1  # + error, sweep, flags, count


@dataclass(frozen=True)
class IKOptions:
    """Tolerances and limits shared by every method (all documented defaults).

    position_tolerance_m: tip position tolerance; None means 1e-3 of the beam length n*l.
    orientation_tolerance_rad: tip orientation tolerance (ignored when position_only).
    theta_max: per-element bend limit |kappa * l| <= theta_max [rad].
    max_iterations: centralized iterations (default 1000), or distributed sweeps (default
        100), before giving up.
    max_step_rad: largest change of any bend angle or twist in one step [rad].
    damping: initial damping lambda (unitless, on the scaled problem).
    local_iterations: distributed only: DLS steps of one window solve at most.
    stall_iterations: iterations (sweeps) without 1e-4 relative progress on the best error
        -> a stall (default 30 iterations, 8 sweeps): escaped by mirroring the bends at most
        MAX_ESCAPES times while the goal is within reach, then local minimum.
    backend: centralized only: "auto" (the C kernel robomat.reference.fastik if it builds), "c" or
        "numpy" (the float reference of this module); IKResult.backend says which ran.
    """

    position_tolerance_m: float | None = None
    orientation_tolerance_rad: float = facts.IK_DEFAULT_ORIENTATION_TOLERANCE_RAD
    theta_max: float = facts.IK_DEFAULT_THETA_MAX_RAD
    max_iterations: int | None = None
    max_step_rad: float = facts.IK_DEFAULT_MAX_STEP_RAD
    damping: float = facts.IK_DEFAULT_DAMPING
    local_iterations: int = facts.IK_DEFAULT_LOCAL_ITERATIONS
    stall_iterations: int | None = None
    planar: bool = False
    position_only: bool = False
    backend: str = "auto"


#: Position rows are divided by L / POSITION_WEIGHT (L = n * l): a tip error of a tenth of
#: the beam weighs like one radian. Why not 1: a window near the base turns everything
#: after it, so with equal weights it splits its effort between the tip's position (its
#: lever arm is long) and its orientation (which the windows near the tip can set almost
#: without moving the tip); weighting position up lets the base fix position and the tip
#: fix orientation. Measured on random reachable goals: 2-4 sweeps instead of 6-65 at
#: n = 100 and 2-4 instead of 52 at n = 1,000; the centralized method is unaffected.
POSITION_WEIGHT = 10.0
DAMPING_MIN = 1e-4
DAMPING_MAX = 1e4
PROGRESS_RELATIVE = 1e-4
#: A window's damping saturates here (the firmware's Q8.24 damping cannot exceed 256).
WINDOW_DAMPING_MAX = 256.0


@dataclass
class IKResult:
    """Outcome of an IK solve. Errors are the true errors of the returned configuration."""

    kappa: FloatArray
    tau: FloatArray
    converged: bool
    status: str
    iterations: int
    local_solves: int
    position_error_m: float
    orientation_error_rad: float
    elapsed_s: float
    method: str
    nodes: int
    length_m: float
    messages: int = 0
    bytes: int = 0
    history: list[float] = field(default_factory=list)
    #: stall escapes taken (ik.MAX_ESCAPES: mirrors of the bends)
    escapes: int = 0
    backend: str = "numpy"  # "c": the centralized method ran in robomat.reference.fastik

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the same field names."""
        out = asdict(self)
        out["kappa"] = [float(v) for v in self.kappa]
        out["tau"] = [float(v) for v in self.tau]
        return out


# ----------------------------------------------------------------------------- validation


def _finite(name: str, value: float) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def validate_goal(goal: Any) -> FloatArray:
    """A 4x4 rigid transform (finite, orthonormal rotation with det +1, last row 0 0 0 1)."""
    g = np.asarray(goal, dtype=float)
    if g.shape != (4, 4):
        raise ValueError(f"goal must be a 4x4 homogeneous transform, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("goal contains NaN or infinity")
    if np.max(np.abs(g[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-9:
        raise ValueError(f"goal's last row must be [0 0 0 1], got {g[3].tolist()}")
    rot = g[:3, :3]
    ortho = float(np.max(np.abs(rot.T @ rot - np.eye(3))))
    if ortho > 1e-6:
        raise ValueError(f"goal rotation is not orthonormal: max |R^T R - I| = {ortho:.2e} "
                         f"(limit 1e-6)")
    det = float(np.linalg.det(rot))
    if det < 0.0:
        raise ValueError(f"goal rotation is a reflection (det = {det:.3f}, must be +1)")
    return g


def _validate(goal: Any, n: Any, length: Any, window: Any, kappa0: Any, tau0: Any,
              opts: IKOptions) -> tuple[FloatArray, int, float, int, FloatArray, FloatArray]:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValueError(f"n must be an integer number of elements, got {n!r}")
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1 element, got {n}")
    length = _finite("length", length)
    if length <= 0.0:
        raise ValueError(f"length must be > 0 m, got {length}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        raise ValueError(f"window must be an integer, got {window!r}")
    if not 1 <= int(window) <= n:
        raise ValueError(f"window must be in 1..n = 1..{n}, got {window}")
    theta_max = _finite("theta_max", opts.theta_max)
    if not 0.0 < theta_max <= math.pi:
        raise ValueError(f"theta_max must be in (0, pi] rad, got {theta_max}")
    if opts.position_tolerance_m is not None and not (
            _finite("position_tolerance_m", opts.position_tolerance_m) > 0.0):
        raise ValueError(f"position_tolerance_m must be > 0, got {opts.position_tolerance_m}")
    if not _finite("orientation_tolerance_rad", opts.orientation_tolerance_rad) > 0.0:
        raise ValueError("orientation_tolerance_rad must be > 0, got "
                         f"{opts.orientation_tolerance_rad}")
    if opts.local_iterations < 1:
        raise ValueError(f"local_iterations must be >= 1, got {opts.local_iterations}")
    g = validate_goal(goal)

    def profile(name: str, value: Any) -> FloatArray:
        if value is None:
            return np.zeros(n)
        arr = np.asarray(value, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or infinity")
        return arr.copy()

    k = profile("kappa0", kappa0)
    t = profile("tau0", tau0)
    k = np.clip(k, -theta_max / length, theta_max / length)
    if opts.planar:
        t[:] = 0.0
    return g, n, length, int(window), k, t


# --------------------------------------------------------------------------- shared math


@dataclass(frozen=True)
class _Problem:
    """What every solver step needs: goal, rows, scaling, tolerances."""

    goal: FloatArray
    length: float
    beam_length: float
    position_scale_m: float
    theta_max: float
    rows: tuple[int, ...]
    planar: bool
    position_only: bool
    pos_tol: float
    ori_tol: float
    max_step: float
    within_reach: bool = True  # |p*| <= n l: stall escapes are worth trying

    @property
    def limit_slack(self) -> float:
        """How close to the bend limit counts as at it [rad]: one Q16.16 curvature LSB in
        theta (l 2^-16 / 2, the rounding of a curvature on the wire) and one Q4.28 LSB, the
        firmware's rule, so that both freeze the same elements at the same inputs (a
        bend within 1e-12 of the limit, as before, told apart values the wire cannot)."""
        return self.length * 2.0**-17 + 2.0**-28

    def scaled_error(self, tip: FloatArray) -> FloatArray:
        e = kin.twist_error(tip, self.goal)
        e[:3] /= self.position_scale_m
        return e[list(self.rows)]

    def cost(self, tip: FloatArray) -> float:
        e = self.scaled_error(tip)
        return float(e @ e)

    def done(self, tip: FloatArray) -> bool:
        dp, dw = kin.pose_error(tip, self.goal)
        if self.planar:
            # Out-of-plane parts of the goal cannot be reached; judge the in-plane ones.
            e = kin.twist_error(tip, self.goal)
            dp = float(math.hypot(e[0], e[2]))
            dw = abs(float(e[4]))
        return dp <= self.pos_tol and (self.position_only or dw <= self.ori_tol)

    def scaled_jacobian(self, jac: FloatArray) -> FloatArray:
        """Rows scaled like the error; kappa columns divided by l (the unknown is theta =
        kappa * l, so d/dtheta = (d/dkappa) / l); tau columns dropped in planar mode."""
        js = jac.copy()
        js[:3] /= self.position_scale_m
        js[:, 0::2] /= self.length
        js = js[list(self.rows)]
        if self.planar:
            js = js[:, 0::2]
        return js


def _problem(goal: FloatArray, n: int, length: float, opts: IKOptions) -> _Problem:
    if opts.planar:
        rows: tuple[int, ...] = (0, 2) if opts.position_only else (0, 2, 4)
    else:
        rows = (0, 1, 2) if opts.position_only else (0, 1, 2, 3, 4, 5)
    beam = n * length
    pos_tol = opts.position_tolerance_m if opts.position_tolerance_m is not None else 1e-3 * beam
    return _Problem(goal=goal, length=length, beam_length=beam,
                    position_scale_m=beam / POSITION_WEIGHT, theta_max=opts.theta_max,
                    rows=rows, planar=opts.planar, position_only=opts.position_only,
                    pos_tol=float(pos_tol), ori_tol=float(opts.orientation_tolerance_rad),
                    max_step=float(opts.max_step_rad),
                    within_reach=bool(np.linalg.norm(goal[:3, 3]) <= beam))


def dls_step(js: FloatArray, e: FloatArray, damping: float) -> FloatArray:
    """Damped least-squares step ``J^T (J J^T + lambda^2 I)^-1 e`` (r x r system, r <= 6)."""
    a = js @ js.T
    a[np.diag_indices_from(a)] += damping * damping
    return js.T @ np.linalg.solve(a, e)


def _theta_tau(q: FloatArray, planar: bool) -> tuple[FloatArray, FloatArray]:
    """Split a step vector into (d theta, d tau) per element."""
    if planar:
        return q, np.zeros_like(q)
    return q[0::2], q[1::2]


def _constrained_step(prob: _Problem, js: FloatArray, e: FloatArray, damping: float,
                      theta: FloatArray, tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One bend-limited DLS step from (theta, tau); returns the new (theta, tau).

    Elements at their bend limit whose step pushes further out are frozen and the step is
    solved again without them, until none pushes out (each pass freezes at least one, so
    at most len(theta) + 1 solves; one pass was not enough at the workspace's extremes,
    where freezing some makes the next ones push out: configurations d and e went from
    1-9 % to 100 % success with the distributed method). Then the step is scaled so that
    no angle moves more than max_step, and bends are clipped to the limit.
    """
    limit = prob.theta_max
    at_limit = np.abs(theta) >= limit - prob.limit_slack
    active = np.ones(js.shape[1], dtype=bool)
    kappa_cols = np.arange(js.shape[1]) if prob.planar else np.arange(0, js.shape[1], 2)
    for _ in range(theta.shape[0] + 1):
        dq = np.zeros(js.shape[1])
        dq[active] = dls_step(js[:, active], e, damping)
        d_theta, _ = _theta_tau(dq, prob.planar)
        pushing = at_limit & (d_theta != 0.0) & (np.sign(d_theta) == np.sign(theta))
        if not np.any(pushing):
            break
        active[kappa_cols[pushing]] = False
    biggest = float(np.max(np.abs(dq))) if dq.size else 0.0
    if biggest > prob.max_step:
        dq *= prob.max_step / biggest
    d_theta, d_tau = _theta_tau(dq, prob.planar)
    new_theta = np.clip(theta + d_theta, -limit, limit)
    new_tau = tau + d_tau
    return new_theta, new_tau


def starts_straight(kappa: Any, tau: Any) -> bool:
    """Every element at kappa = tau = 0: the distributed methods then skip the first
    backward pass (every node knows what it would bring; IK_GOAL's straight-start flag)."""
    return not (np.any(kappa) or np.any(tau))


def wrap_angle(x: FloatArray) -> FloatArray:
    """Wrap twists to [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2.0 * np.pi) - np.pi


def _off_plane(prob: _Problem) -> bool:
    """A planar beam cannot reach a goal outside the x-z plane (or turned out of it)."""
    goal = prob.goal
    if abs(goal[1, 3]) > prob.pos_tol:
        return True
    return not prob.position_only and bool(np.max(np.abs(goal[:3, 1] - [0.0, 1.0, 0.0]))
                                           > prob.ori_tol)


def _finish(prob: _Problem, kappa: FloatArray, tau: FloatArray, converged: bool,
            stalled: bool, goal: FloatArray, n: int,
            length: float) -> tuple[bool, str, float, float]:
    """(converged, status, position error [m], orientation error [rad]) of the result."""
    tip = kin.tip_pose(kappa, tau, length)
    dp, dw = kin.pose_error(tip, goal)
    if prob.planar and _off_plane(prob):
        # The in-plane part may be solved; the goal itself is not reached.
        return False, "unreachable", dp, dw
    if converged:
        return True, "converged", dp, dw
    reach = float(np.linalg.norm(goal[:3, 3]))
    if reach > n * length * (1.0 + 1e-9):
        return False, "unreachable", dp, dw
    return False, ("local_minimum" if stalled else "max_iterations"), dp, dw
