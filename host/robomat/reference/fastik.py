"""The centralized IK compiled: ``host/csrc/rm_fastik.c`` (double precision) through cffi.

``robomat.reference.ik.solve(method="centralized")`` runs this by default (``IKResult.backend ==
"c"``); ``backend="numpy"`` runs the numpy reference ``robomat.reference.ik._solve_centralized``
instead, which stays as it is and checks this one: tests/test_fastik.py holds them together
to 1e-12 on drawn beams and goals (tip pose, Jacobian, solved curvatures, iterations,
status, escapes). The C is a step-for-step mirror of the reference (same damping schedule,
step clamping, bend-limit active set with its one-LSB at-limit slack, stall escapes and the
best pose kept over them, termination), so it takes the same iterations wherever the
reference repeats itself (on a plateau an ulp-sized improvement can decide when the damping
overflows, and there the reference run on the goal moved by one ulp stops elsewhere too,
e.g. 122 instead of 125 iterations: tests/test_fastik.py); what it removes is numpy's
per-call overhead on small arrays (about 1.6 ms per iteration at n = 100 in
``chain_prefix``, ``jacobian_from_frames``, ``cross`` and ``moveaxis``).

The kernel is host-only: it is not part of ``firmware/core/`` (fixed point, no float) and
is built as its own small cffi module, the way :mod:`robomat._native` builds the firmware
library: compiled on first use into ``build/host/<name>_<tag>/`` with the project's strict
flags (``-Wall -Wextra -Werror -pedantic``), rebuilt whenever its source or the flags
change. It allocates nothing: every call passes a numpy workspace.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._native import load_kernel
from .kinematics import FloatArray

#: The host-only C of this module (in robomat._native.CSRC, never compiled into the M0
#: image).
SOURCES = ("rm_fastik.c",)
HEADERS = ("rm_fastik.h",)

#: Values of ``IKOptions.backend``: ``auto`` = the C kernel if it builds, else numpy.
BACKENDS = ("auto", "c", "numpy")

#: ik._solve_centralized starts every solve at this damping (a literal there: the
#: centralized method does not read IKOptions.damping, which configures the windows).
INITIAL_DAMPING = 0.05


@cache
def load() -> ModuleType:
    """Compile (if needed) and import the kernel's cffi module (``.ffi``, ``.lib``)."""
    return load_kernel("fastik", SOURCES, HEADERS)


@cache
def _auto() -> str:
    """``"c"`` if the kernel builds and loads here, else ``"numpy"`` (with one warning)."""
    try:
        load()
    except Exception as exc:  # no compiler, no cffi backend: the reference still works
        warnings.warn(f"robomat.reference.fastik unavailable, the centralized IK runs on numpy: "
                      f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=3)
        return "numpy"
    return "c"


def backend_for(method: str, backend: str) -> str:
    """Which implementation runs ``method``: ``"c"`` or ``"numpy"``.

    Only the centralized method has a compiled path; ``backend`` is ``IKOptions.backend``
    (``auto``, ``c``, ``numpy``). ValueError names a bad value.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if method != "centralized" or backend == "numpy":
        return "numpy"
    return "c" if backend == "c" else _auto()


# ----------------------------------------------------------------------- kinematics


def _profile(kappa: ArrayLike, tau: ArrayLike) -> tuple[FloatArray, FloatArray]:
    k = np.ascontiguousarray(np.atleast_1d(np.asarray(kappa, dtype=float)))
    t = np.ascontiguousarray(np.atleast_1d(np.asarray(tau, dtype=float)))
    if k.ndim != 1 or t.shape != k.shape or k.shape[0] < 1:
        raise ValueError(f"kappa and tau must be non-empty 1-D arrays of one length, got "
                         f"shapes {k.shape} and {t.shape}")
    return k, t


def _homogeneous(affine: FloatArray) -> FloatArray:
    """(m, 12) row-major 3x4 transforms -> (m, 4, 4)."""
    out = np.zeros((affine.shape[0], 4, 4))
    out[:, :3, :] = affine.reshape(-1, 3, 4)
    out[:, 3, 3] = 1.0
    return out


def frames(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Frames ``F_0 .. F_n``, shape (n+1, 4, 4), like
    :func:`robomat.reference.kinematics.frames`."""
    k, t = _profile(kappa, tau)
    mod = load()
    n = k.shape[0]
    out = np.empty((n + 1, 12))
    mod.lib.rm_fastik_frames(n, _ptr(mod, k), _ptr(mod, t), float(length), _ptr(mod, out))
    return _homogeneous(out)


def tip_pose(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Tip pose ``F_n`` (4, 4), like :func:`robomat.reference.kinematics.tip_pose`."""
    return frames(kappa, tau, length)[-1]


def jacobian(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Geometric Jacobian (6, 2n), like :func:`robomat.reference.kinematics.jacobian`."""
    k, t = _profile(kappa, tau)
    mod = load()
    n = k.shape[0]
    fr = np.empty((n + 1, 12))
    mod.lib.rm_fastik_frames(n, _ptr(mod, k), _ptr(mod, t), float(length), _ptr(mod, fr))
    jac = np.empty((6, 2 * n))
    mod.lib.rm_fastik_jacobian(n, _ptr(mod, k), _ptr(mod, t), float(length), _ptr(mod, fr),
                               _ptr(mod, jac))
    return jac


def _ptr(mod: ModuleType, arr: FloatArray) -> Any:
    return mod.ffi.from_buffer("double[]", arr)


# ------------------------------------------------------------------------------ solver


def _kernel(prob: Any, kappa: FloatArray, tau: FloatArray, length: float,
            max_iterations: int, stall: int) -> tuple[FloatArray, FloatArray, FloatArray, Any]:
    """Run rm_fastik_solve: (bend angles theta [rad], raw twists [rad], history, result)."""
    from . import ik  # not at import time: ik imports this module

    mod = load()
    ffi, lib = mod.ffi, mod.lib
    n = int(kappa.shape[0])
    p = ffi.new("rm_fastik_problem_t *")
    p.n = n
    p.length_m = float(length)
    p.position_scale_m = float(prob.position_scale_m)
    p.theta_max_rad = float(prob.theta_max)
    p.pos_tol_m = float(prob.pos_tol)
    p.ori_tol_rad = float(prob.ori_tol)
    p.max_step_rad = float(prob.max_step)
    p.damping = INITIAL_DAMPING
    p.damping_min = ik.DAMPING_MIN
    p.damping_max = ik.DAMPING_MAX
    p.progress_relative = ik.PROGRESS_RELATIVE
    p.limit_slack_rad = float(prob.limit_slack)  # the reference's value, not a C copy of it
    p.planar = 1 if prob.planar else 0
    p.position_only = 1 if prob.position_only else 0
    p.max_iterations = int(max_iterations)
    p.stall_iterations = int(stall)
    # Read at every call, like the reference does: tests switch escapes off by patching it.
    p.max_escapes = int(ik.MAX_ESCAPES)
    p.within_reach = 1 if prob.within_reach else 0
    goal = np.ascontiguousarray(prob.goal, dtype=float).reshape(16)
    ffi.memmove(p.goal, ffi.from_buffer("double[]", goal), 16 * 8)
    k_in = np.ascontiguousarray(kappa, dtype=float)
    t_io = np.array(tau, dtype=float)
    theta = np.empty(n)
    history = np.empty(max(int(max_iterations), 0) + 1)
    size = int(lib.rm_fastik_work_doubles(n))
    work = np.empty(size)
    res = ffi.new("rm_fastik_result_t *")
    err = lib.rm_fastik_solve(p, _ptr(mod, k_in), _ptr(mod, t_io), _ptr(mod, theta),
                              _ptr(mod, history), _ptr(mod, work), size, res)
    if err != lib.RM_FASTIK_OK:
        raise ValueError(f"rm_fastik_solve rejected its arguments (error {err}): n = {n}, "
                         f"length = {length} m, max_iterations = {max_iterations}, "
                         f"stall = {stall}")
    return theta, t_io, history[:int(res.iterations) + 1], res


def solve_centralized(prob: Any, kappa: FloatArray, tau: FloatArray, length: float,
                      max_iterations: int, stall: int, generic: bool = False,
                      ) -> tuple[FloatArray, FloatArray, bool, bool, int, int, list[float]]:
    """The C twin of ``robomat.reference.ik._solve_centralized`` (same arguments and return value:
    kappa [1/m], wrapped tau [rad], converged, stalled, iterations, escapes, history of the
    scaled error norm). ``prob`` is an ``ik._Problem``."""
    from . import ik

    if generic:
        raise ValueError("the generic method has no compiled path")
    theta, tau_raw, history, res = _kernel(prob, kappa, tau, length, max_iterations, stall)
    return (theta / length, ik.wrap_angle(tau_raw), bool(res.converged), bool(res.stalled),
            int(res.iterations), int(res.escapes), history.tolist())


def solve(goal: Any, n: int, length: float, window: int, kappa0: Any, tau0: Any,
          planar: bool, position_only: bool, options: Any,
          overrides: dict[str, Any]) -> Any:
    """``robomat.reference.ik.solve(method="centralized")`` on the kernel, or None when the options
    pick the numpy reference (``backend="numpy"``, or ``"auto"`` where the kernel does not
    build). Same arguments, validation and errors as ik.solve, and the same IKResult
    (``backend="c"``); its pose errors come from the kernel's frames of the returned pose
    (the best over all escapes when not converged), which agree with the reference's
    recomputed tip to rounding. Options are merged with
    ``dataclasses.replace`` instead of ik's ``asdict`` (a deep copy, 15 us a call)."""
    from . import ik

    opts = options or ik.IKOptions()
    unknown = set(overrides) - set(ik.IKOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown IK option(s): {', '.join(sorted(unknown))}")
    opts = replace(opts, **{**overrides, "planar": planar, "position_only": position_only})
    if backend_for("centralized", opts.backend) != "c":
        return None
    g, n, length, window, k, t = ik._validate(goal, n, length, window, kappa0, tau0, opts)
    prob = ik._problem(g, n, length, opts)
    max_it = opts.max_iterations if opts.max_iterations is not None else 1000
    stall = opts.stall_iterations if opts.stall_iterations is not None else 30
    start = time.perf_counter()
    theta, tau_raw, history, res = _kernel(prob, k, t, length, max_it, stall)
    elapsed = time.perf_counter() - start
    converged, stalled = bool(res.converged), bool(res.stalled)
    # ik._finish's verdict, on the kernel's errors.
    if prob.planar and ik._off_plane(prob):
        converged, status = False, "unreachable"
    elif converged:
        status = "converged"
    elif float(np.linalg.norm(g[:3, 3])) > n * length * (1.0 + 1e-9):
        status = "unreachable"
    else:
        status = "local_minimum" if stalled else "max_iterations"
    iterations = int(res.iterations)
    return ik.IKResult(kappa=theta / length, tau=ik.wrap_angle(tau_raw), converged=converged,
                       status=status, iterations=iterations, local_solves=iterations,
                       position_error_m=float(res.position_error_m),
                       orientation_error_rad=float(res.orientation_error_rad),
                       elapsed_s=elapsed, method="centralized", nodes=n, length_m=length,
                       history=history.tolist(), escapes=int(res.escapes), backend="c")
