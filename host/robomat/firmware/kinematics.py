"""The fixed-point C kinematics and distributed IK (``firmware/core/rm_kin``, ``rm_ik``) from
Python, converted back to floats.

Inputs are quantised to the firmware's formats first (:func:`quantize_kinematics`):
curvature [1/m] and twist [rad] to Q16.16 (the wire), element length [m] to Q2.30. The C then
computes in integers only; see ``docs/fixed_point.md`` for the formats and error budget.

:func:`solve_distributed` runs the C node steps over a chain of n C node contexts exactly
like the float reference does with its Python nodes: the symmetric schedule the beam runs
(``rm_ik_on_forward`` / ``rm_ik_on_backward``, as ``robomat.reference.ik_symmetric``; the
default) or, with ``symmetric=False``, the forward-only one (``rm_ik_on_prefix`` /
``rm_ik_make_suffix`` / ``rm_ik_on_suffix``, as ``robomat.reference.ik._solve_distributed``).
The sweeps run in the C chain driver ``rm_ik_chain_solve`` (it only passes messages
between the per-node handlers); :func:`solve_distributed_stepwise` is the same loop written
in Python, kept as the readable reference and tested to give the identical result.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from .. import facts
from .._native import load
from ..reference import ik, ik_symmetric
from ..reference import kinematics as kin
from ..reference.kinematics import FloatArray

__all__ = ["element_transform", "tip_pose", "solve_distributed", "solve_distributed_stepwise",
           "quantize_kinematics", "FIRMWARE_WINDOW_MAX"]

Q16 = float(1 << 16)
Q24 = float(1 << 24)
Q28 = float(1 << 28)
Q30 = float(1 << 30)
Q32 = float(1 << 32)
FIRMWARE_WINDOW_MAX = facts.IK_WINDOW_MAX
_MAX_LENGTH_M = 2.0 - 1.0 / Q30


def _lib() -> tuple[Any, Any]:
    mod = load()
    return mod.ffi, mod.lib


def _q(value: float, scale: float, name: str, lo: float, hi: float) -> int:
    if not lo <= value <= hi:
        raise ValueError(f"{name} = {value} is outside the firmware range [{lo}, {hi}]")
    return int(round(value * scale))


def _q16(value: float, name: str) -> int:
    return _q(float(value), Q16, name, -32768.0, 32767.99998)


def _length_q30(length: float) -> int:
    length = float(length)
    if not 0.0 < length <= _MAX_LENGTH_M:
        raise ValueError(f"length must be in (0, {_MAX_LENGTH_M:.6f}] m for the firmware "
                         f"(Q2.30), got {length}")
    return max(1, int(round(length * Q30)))


def quantize_kinematics(kappa: Any, tau: Any,
                        length: float) -> tuple[FloatArray, FloatArray, float]:
    """The values the firmware actually computes with: (kappa, tau) rounded to Q16.16 and the
    length to Q2.30, back as floats (compare the C against the float reference at these)."""
    k = np.round(np.asarray(kappa, dtype=float) * Q16) / Q16
    t = np.round(np.asarray(tau, dtype=float) * Q16) / Q16
    return k, t, _length_q30(length) / Q30


def _pose_to_float(ffi: Any, pose: Any) -> FloatArray:
    out = np.eye(4)
    for i in range(3):
        for j in range(3):
            out[i, j] = pose.r[i][j] / Q30
        out[i, 3] = pose.p_q32[i] / Q32
    return out


def element_transform(kappa: float, tau: float, length: float) -> FloatArray:
    """Element transform T = Rz(tau) Arc(kappa, l) computed by the C core, shape (4, 4).

    kappa [1/m] and tau [rad] are quantised to Q16.16, length [m] to Q2.30; |kappa l| must
    be <= 4 rad (the C saturates beyond; here it is an error)."""
    ffi, lib = _lib()
    out = ffi.new("rm_pose_t *")
    lq = _length_q30(length)
    err = lib.rm_kin_element_kappa(out, _q16(kappa, "kappa"), _q16(tau, "tau"), lq)
    if err != 0:
        raise ValueError(f"|kappa * length| = {abs(kappa * length):.4g} rad exceeds the "
                         f"firmware limit of 4 rad")
    return _pose_to_float(ffi, out)


def tip_pose(kappa: Any, tau: Any, length: float) -> FloatArray:
    """Tip pose F_n of the chain computed by the C core (sequential products,
    re-orthonormalised every 16 elements), shape (4, 4)."""
    k, t = kin._as_profile(kappa, tau)
    ffi, lib = _lib()
    n = k.shape[0]
    kq = ffi.new("q16_16_t[]", [_q16(v, "kappa") for v in k])
    tq = ffi.new("q16_16_t[]", [_q16(v, "tau") for v in t])
    out = ffi.new("rm_pose_t *")
    err = lib.rm_kin_chain(out, kq, tq, n, _length_q30(length))
    if err != 0:
        raise ValueError("an element's |kappa * length| exceeds the firmware limit of 4 rad")
    return _pose_to_float(ffi, out)


# ----------------------------------------------------------------------- distributed IK


def _options(opts: ik.IKOptions, ffi: Any, lib: Any) -> Any:
    c = ffi.new("rm_ik_options_t *")
    lib.rm_ik_options_default(c)
    if opts.position_tolerance_m is not None:
        c.position_tolerance_m_q32 = max(1, int(round(opts.position_tolerance_m * Q32)))
    c.orientation_tolerance_rad_q28 = max(1, _q(opts.orientation_tolerance_rad, Q28,
                                                "orientation_tolerance_rad", 0.0, 4.0))
    c.theta_max_rad_q28 = _q(opts.theta_max, Q28, "theta_max", 0.0, math.pi)
    c.max_step_rad_q28 = max(1, _q(opts.max_step_rad, Q28, "max_step_rad", 0.0, 4.0))
    c.damping_q24 = max(1, _q(opts.damping, Q24, "damping", 0.0, 255.0))
    if not 1 <= opts.local_iterations <= 255:
        raise ValueError(f"local_iterations must be in 1..255 for the firmware, got "
                         f"{opts.local_iterations}")
    c.local_iterations = int(opts.local_iterations)
    stall = (opts.stall_iterations if opts.stall_iterations is not None
             else facts.IK_DEFAULT_STALL_SWEEPS)
    if not 1 <= stall <= 65535:
        raise ValueError(f"stall_iterations must be in 1..65535 sweeps for the firmware, got "
                         f"{stall}")
    c.stall_sweeps = int(stall)
    return c


def _goal_msg(goal: FloatArray, opts: ik.IKOptions, ffi: Any, straight: bool,
              symmetric: bool) -> Any:
    msg = ffi.new("rm_ik_goal_msg_t *")
    quat, pos = ik.pose_to_wire(goal)
    for i in range(4):
        msg.quat_q30[i] = max(-(1 << 30), min(1 << 30, int(round(quat[i] * Q30))))
    for i in range(3):
        msg.position_q16[i] = _q16(pos[i], "goal position")
    msg.flags = (1 if opts.planar else 0) | (2 if opts.position_only else 0) \
        | (4 if straight else 0) | (8 if symmetric else 0)
    return msg


class _Chain:
    """n C node contexts in one buffer, initialised like ik._solve_distributed's nodes."""

    def __init__(self, goal: Any, n: int, length: float, window: int, kappa0: Any, tau0: Any,
                 planar: bool, position_only: bool, overrides: dict[str, Any],
                 symmetric: bool = True) -> None:
        unknown = set(overrides) - set(ik.IKOptions.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown IK option(s): {', '.join(sorted(unknown))}")
        opts = ik.IKOptions(**{**asdict(ik.IKOptions()), **overrides, "planar": planar,
                               "position_only": position_only})
        g, n, length, window, k, t = ik._validate(goal, n, length, window, kappa0, tau0, opts)
        if window > FIRMWARE_WINDOW_MAX:
            raise ValueError(f"window must be <= {FIRMWARE_WINDOW_MAX} in the firmware, "
                             f"got {window}")
        self.ffi, self.lib = _lib()
        self.opts, self.goal, self.n, self.length, self.window = opts, g, n, length, window
        self.prob = ik._problem(g, n, length, opts)
        self.max_sweeps = (opts.max_iterations if opts.max_iterations is not None
                           else facts.IK_DEFAULT_MAX_SWEEPS)
        copts = _options(opts, self.ffi, self.lib)
        lq = _length_q30(length)
        size = self.lib.rm_ik_node_size()
        self._buf = self.ffi.new("uint8_t[]", size * n)
        self.nodes = self.ffi.cast("rm_ik_node_t *", self._buf)
        pair = self.ffi.new("rm_ik_pair_t *")
        for i in range(n):
            pair.kappa_q16 = _q16(k[i], "kappa0")
            pair.tau_q16 = _q16(float(ik.wrap_angle(t[i])), "tau0")
            err = self.lib.rm_ik_node_init(self.node(i), i, n, window, lq, pair[0], copts)
            if err != 0:
                raise ValueError(f"rm_ik_node_init rejected node {i} (error {err})")
        # A straight start skips the first backward pass, as ik._solve_distributed does.
        self.straight = ik.starts_straight(k, t)
        self.symmetric = symmetric
        self.goal_msg = _goal_msg(g, opts, self.ffi, self.straight, symmetric)

    def node(self, i: int) -> Any:
        return self.lib.rm_ik_node_at(self.nodes, i)

    def values(self) -> tuple[FloatArray, FloatArray]:
        k = np.empty(self.n)
        t = np.empty(self.n)
        for i in range(self.n):
            v = self.lib.rm_ik_node_value(self.node(i))
            k[i] = v.kappa_q16 / Q16
            t[i] = v.tau_q16 / Q16
        return k, t

    def local_solves(self) -> int:
        return sum(int(self.lib.rm_ik_node_local_solves(self.node(i))) for i in range(self.n))

    def result(self, converged: bool, stalled: bool, sweeps: int, messages: int,
               history_q24: list[int], start: float, done_pass: bool = False) -> ik.IKResult:
        """The solve's IKResult; ``done_pass``: the symmetric solve ended with IK_DONE."""
        escapes = int(self.lib.rm_ik_node_escapes(self.node(0)))
        k, t = self.values()
        local_solves = self.local_solves()
        elapsed = time.perf_counter() - start
        # True errors of the returned configuration, from the float kinematics.
        converged, status, dp, dw = ik._finish(self.prob, k, t, converged, stalled, self.goal,
                                               self.n, self.length)
        w = self.window
        first = 0 if self.straight else ik.suffix_message_bytes(w)
        if self.symmetric:  # the wire forms' sizes (ik_symmetric.pass_message_bytes)
            planar = self.opts.planar
            fwd, bwd, done = (ik_symmetric.pass_message_bytes(kind, w, planar)
                              for kind in ("forward", "backward", "done"))
            per = sweeps * (fwd + bwd) - (bwd - done if done_pass else 0)
        else:
            per = sweeps * (ik.prefix_message_bytes(w) + ik.suffix_message_bytes(w))
        nbytes = (self.n - 1) * (ik.goal_message_bytes() + first + per)
        return ik.IKResult(kappa=k, tau=t, converged=converged, status=status,
                           iterations=sweeps, local_solves=local_solves, position_error_m=dp,
                           orientation_error_rad=dw, elapsed_s=elapsed, method="firmware",
                           nodes=self.n, length_m=self.length, messages=messages, bytes=nbytes,
                           history=[h / Q24 for h in history_q24], escapes=escapes)


def solve_distributed(goal: Any, n: int, length: float, window: int = FIRMWARE_WINDOW_MAX,
                      kappa0: Any = None, tau0: Any = None, planar: bool = False,
                      position_only: bool = False, symmetric: bool = True,
                      **options: Any) -> ik.IKResult:
    """The distributed IK of ``robomat.reference.ik`` run by the fixed-point C node step on n C node
    contexts; returns an :class:`robomat.reference.ik.IKResult` with ``method="firmware"``.

    Arguments as :func:`robomat.reference.ik.solve` (``options`` are
    :class:`robomat.reference.ik.IKOptions` fields). ``window`` is at most 3 in the firmware.
    The reported errors are the true errors of the returned configuration (float
    kinematics); ``history`` holds the scaled tip error after each sweep (Q8.24, as floats:
    the last measurement of the sweep). ``symmetric`` (default, what the beam runs): every
    pass solves (:mod:`robomat.reference.ik_symmetric`); False: the forward-only schedule
    of ``robomat.reference.ik.solve(method="distributed")``.
    """
    chain = _Chain(goal, n, length, window, kappa0, tau0, planar, position_only, options,
                   symmetric)
    ffi, lib = chain.ffi, chain.lib
    start = time.perf_counter()
    history = ffi.new("uint32_t[]", chain.max_sweeps + 1)
    res = ffi.new("rm_ik_chain_result_t *")
    err = lib.rm_ik_chain_solve(chain.nodes, chain.n, chain.goal_msg, chain.max_sweeps,
                                history, res)
    if err != 0:
        raise RuntimeError(f"rm_ik_chain_solve failed with error {err}")
    hist = [int(history[i]) for i in range(res.sweeps + 1)]
    return chain.result(bool(res.converged), bool(res.stalled), int(res.sweeps),
                        int(res.messages), hist, start, bool(res.done_pass))


def solve_distributed_stepwise(goal: Any, n: int, length: float,
                               window: int = FIRMWARE_WINDOW_MAX,
                               kappa0: Any = None, tau0: Any = None, planar: bool = False,
                               position_only: bool = False, symmetric: bool = True,
                               **options: Any) -> ik.IKResult:
    """:func:`solve_distributed` with the sweeps driven from Python, one C handler call per
    node and message, line for line like ``ik_symmetric.solve_symmetric`` (or, with
    ``symmetric=False``, ``ik._solve_distributed``) (slow; the reference)."""
    chain = _Chain(goal, n, length, window, kappa0, tau0, planar, position_only, options,
                   symmetric)
    ffi, lib = chain.ffi, chain.lib
    start = time.perf_counter()
    n = chain.n
    for i in range(n):
        if lib.rm_ik_set_goal(chain.node(i), chain.goal_msg) != 0:
            raise RuntimeError(f"node {i} rejected the goal")
    messages = n - 1
    smsg = ffi.new("rm_ik_suffix_msg_t *")

    def backward(error_q24: int, done: int, sweep: int) -> None:
        nonlocal messages
        for j in range(n - 1, 0, -1):
            lib.rm_ik_make_suffix(chain.node(j), error_q24, done, sweep, smsg)
            if lib.rm_ik_on_suffix(chain.node(j - 1), smsg) != 0:
                raise RuntimeError(f"node {j - 1} rejected a suffix message")
        messages += n - 1

    if not chain.straight:
        backward(lib.RM_IK_ERROR_UNMEASURED, 0, 0)
    err_p = ffi.new("uint32_t *")
    done_p = ffi.new("uint8_t *")
    lib.rm_ik_chain_error(chain.nodes, n, err_p, done_p)
    error = int(err_p[0])
    history = [error]
    if symmetric:
        return _symmetric_sweeps(chain, messages, history, start)
    sweeps = 0
    converged = stalled = False
    msgs = [ffi.new("rm_ik_prefix_msg_t *"), ffi.new("rm_ik_prefix_msg_t *")]
    while not converged and sweeps < chain.max_sweeps:
        sweeps += 1
        msg_in: Any = ffi.NULL
        tip_error = tip_done = 0
        for i in range(n):
            out = msgs[i % 2]
            if msg_in != ffi.NULL:
                msg_in.sweep = sweeps
            rc = lib.rm_ik_on_prefix(chain.node(i), msg_in, out, err_p, done_p)
            if rc < 0:
                raise RuntimeError(f"node {i} rejected a prefix message (error {rc})")
            if rc == 0:
                tip_error, tip_done = int(err_p[0]), int(done_p[0])
            msg_in = out
        messages += n - 1
        backward(tip_error, tip_done, sweeps)
        error, converged = tip_error, bool(tip_done)
        history.append(error)
        # node 0's stall rule (rm_ik's note_error, with its escapes) decides a stall
        if not converged and lib.rm_ik_node_stalled(chain.node(0)):
            stalled = True
            break
    return chain.result(converged, stalled, sweeps, messages, history, start)


def _symmetric_sweeps(chain: _Chain, messages: int, history: list[int],
                      start: float) -> ik.IKResult:
    """The sweeps of ``ik_symmetric.solve_symmetric`` on the C nodes, one handler call per
    node and message: a forward pass, then a backward pass unless the tip met the goal
    (then the pass that only says so); node 0 decides after each backward pass."""
    ffi, lib, n = chain.ffi, chain.lib, chain.n
    err_p = ffi.new("uint32_t *")
    done_p = ffi.new("uint8_t *")
    msgs = [ffi.new("rm_ik_pass_msg_t *"), ffi.new("rm_ik_pass_msg_t *")]
    sweeps = 0
    converged = stalled = done_pass = False
    while not converged and sweeps < chain.max_sweeps:
        sweeps += 1
        msg_in: Any = ffi.NULL
        for i in range(n):
            out = msgs[i % 2]
            if lib.rm_ik_on_forward(chain.node(i), msg_in, out, err_p, done_p) < 0:
                raise RuntimeError(f"node {i} rejected a forward message")
            msg_in = out
        messages += 2 * (n - 1)  # this pass, and the backward or done one after it
        done_pass = bool(done_p[0])
        if not done_pass:
            msg_in = ffi.NULL
            for j in range(n - 1, -1, -1):
                out = msgs[j % 2]
                if lib.rm_ik_on_backward(chain.node(j), msg_in, out, err_p, done_p) < 0:
                    raise RuntimeError(f"node {j} rejected a backward message")
                msg_in = out
        converged = bool(done_p[0])
        history.append(int(err_p[0]))
        if not converged and lib.rm_ik_node_stalled(chain.node(0)):
            stalled = True
            break
    return chain.result(converged, stalled, sweeps, messages, history, start, done_pass)
