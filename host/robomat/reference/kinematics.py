"""Float reference kinematics of the beam (normative convention: DESIGN.md).

Element i has curvature ``kappa[i]`` [1/m], twist ``tau[i]`` [rad] and arc length
``length`` [m]. Its transform is ``T_i = Rz(tau_i) @ Arc(kappa_i, length)``; frames are
``F_0 = I``, ``F_{i+1} = F_i @ T_i`` and the tip pose is ``F_n``.

The arc's translation is written with the unnormalised sinc, ``sinc(x) = sin(x)/x``:

    (1 - cos t) / k = l * (t/2) * sinc(t/2)**2        sin(t) / k = l * sinc(t)

which is exact, smooth through ``k = 0`` and never divides by a small curvature.

Everything is vectorised over elements; chains are multiplied by a parallel prefix scan
(log2(n) batched matrix products) so FK of 10,000 elements takes a few milliseconds.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def sinc(x: ArrayLike) -> FloatArray:
    """Unnormalised sinc ``sin(x)/x`` (1 at 0), smooth everywhere."""
    return np.sinc(np.asarray(x, dtype=float) / np.pi)


def _as_profile(kappa: ArrayLike, tau: ArrayLike) -> tuple[FloatArray, FloatArray]:
    k = np.atleast_1d(np.asarray(kappa, dtype=float))
    t = np.atleast_1d(np.asarray(tau, dtype=float))
    if k.ndim != 1 or t.shape != k.shape:
        raise ValueError(f"kappa and tau must be 1-D arrays of one length, got shapes "
                         f"{k.shape} and {t.shape}")
    return k, t


def element_transforms(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Transforms of all elements, shape (n, 4, 4)."""
    k, tw = _as_profile(kappa, tau)
    n = k.shape[0]
    theta = k * length
    c, s = np.cos(theta), np.sin(theta)
    ct, st = np.cos(tw), np.sin(tw)
    half = 0.5 * theta
    x_local = length * half * sinc(half) ** 2    # (1 - cos t) / k
    z_local = length * sinc(theta)               # sin t / k
    out = np.zeros((n, 4, 4))
    # Rz(tau) @ Ry(theta): columns are Rz's x and y axes turned about y.
    out[:, 0, 0] = ct * c
    out[:, 0, 1] = -st
    out[:, 0, 2] = ct * s
    out[:, 1, 0] = st * c
    out[:, 1, 1] = ct
    out[:, 1, 2] = st * s
    out[:, 2, 0] = -s
    out[:, 2, 2] = c
    out[:, 0, 3] = ct * x_local
    out[:, 1, 3] = st * x_local
    out[:, 2, 3] = z_local
    out[:, 3, 3] = 1.0
    return out


def element_transform(kappa: float, tau: float, length: float) -> FloatArray:
    """Transform of one element, shape (4, 4)."""
    return element_transforms([kappa], [tau], length)[0]


def chain_prefix(transforms: FloatArray) -> FloatArray:
    """Inclusive prefix products ``T_0, T_0 T_1, ..., T_0 ... T_{n-1}`` (Hillis-Steele scan)."""
    acc = np.array(transforms, dtype=float, copy=True)
    n = acc.shape[0]
    step = 1
    while step < n:
        acc[step:] = acc[:-step] @ acc[step:]
        step *= 2
    return acc


def chain_product(transforms: FloatArray) -> FloatArray:
    """Product ``T_0 @ T_1 @ ... @ T_{n-1}`` by pairwise reduction (order kept)."""
    acc = np.asarray(transforms, dtype=float)
    if acc.shape[0] == 0:
        return np.eye(4)
    while acc.shape[0] > 1:
        if acc.shape[0] % 2:
            last = acc[-1:]
            acc = np.concatenate([acc[:-2:2] @ acc[1:-1:2], last])
        else:
            acc = acc[0::2] @ acc[1::2]
    return acc[0].copy()


def frames(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Frames ``F_0 = I, ..., F_n`` of the chain, shape (n+1, 4, 4)."""
    transforms = element_transforms(kappa, tau, length)
    out = np.empty((transforms.shape[0] + 1, 4, 4))
    out[0] = np.eye(4)
    out[1:] = chain_prefix(transforms)
    return out


def tip_pose(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Tip pose ``F_n``, shape (4, 4)."""
    return chain_product(element_transforms(kappa, tau, length))


def _arc_velocity_factors(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``d/dk`` of the arc's local end point, divided by ``l**2``: (x factor, z factor).

    x: d[(1 - cos t)/k]/dk / l^2 = sinc(t/2) * (cos(t/2) - sinc(t/2)/2)   (no cancellation)
    z: d[sin(t)/k]/dk / l^2 = (t cos t - sin t) / t^2, which cancels for small t, so a
       Taylor series (error < 1e-16 for |t| < 0.05) is used there.
    """
    half = 0.5 * theta
    fx = sinc(half) * (np.cos(half) - 0.5 * sinc(half))
    t2 = theta * theta
    series = -theta / 3.0 * (1.0 - t2 / 10.0 * (1.0 - t2 / 28.0 * (1.0 - t2 / 54.0)))
    small = np.abs(theta) < 0.05
    safe = np.where(small, 1.0, theta)
    exact = (safe * np.cos(safe) - np.sin(safe)) / (safe * safe)
    fz = np.where(small, series, exact)
    return fx, fz


def jacobian_from_frames(kappa: FloatArray, tau: FloatArray, length: float,
                         frame_stack: FloatArray, tip: FloatArray) -> FloatArray:
    """Geometric Jacobian (6, 2n) given the frames before each element and the tip pose.

    ``frame_stack[i]`` is the world pose of element i's base (shape (n+1, 4, 4) or (n, 4, 4));
    ``tip`` is the world pose the Jacobian is taken at. Rows: linear velocity, then angular
    velocity, both in the world frame. Columns: ``kappa_0, tau_0, kappa_1, tau_1, ...``.
    """
    n = kappa.shape[0]
    base = frame_stack[:n]
    ends = frame_stack[1:n + 1]
    p_tip = tip[:3, 3]
    rot = base[:, :3, :3]
    origin = base[:, :3, 3]
    # d/dtau_i: rotation about the local z axis through F_i's origin.
    z_axis = rot[:, :, 2]
    j_tau_ang = z_axis
    j_tau_lin = np.cross(z_axis, p_tip - origin)
    # d/dkappa_i: in the frame G = F_i Rz(tau_i) the end point moves by d a / dk and the rest
    # of the chain turns about G's y axis by l (theta = kappa * l).
    ct, st = np.cos(tau), np.sin(tau)
    g_x = rot[:, :, 0] * ct[:, None] + rot[:, :, 1] * st[:, None]
    g_y = -rot[:, :, 0] * st[:, None] + rot[:, :, 1] * ct[:, None]
    g_z = rot[:, :, 2]
    fx, fz = _arc_velocity_factors(kappa * length)
    l2 = length * length
    end_velocity = g_x * (l2 * fx)[:, None] + g_z * (l2 * fz)[:, None]
    j_k_ang = g_y * length
    j_k_lin = end_velocity + np.cross(j_k_ang, p_tip - ends[:, :3, 3])
    jac = np.empty((6, 2 * n))
    jac[:3, 0::2] = j_k_lin.T
    jac[3:, 0::2] = j_k_ang.T
    jac[:3, 1::2] = j_tau_lin.T
    jac[3:, 1::2] = j_tau_ang.T
    return jac


def jacobian(kappa: ArrayLike, tau: ArrayLike, length: float) -> FloatArray:
    """Analytic geometric Jacobian of the tip pose, shape (6, 2n) (see jacobian_from_frames)."""
    k, t = _as_profile(kappa, tau)
    f = frames(k, t, length)
    return jacobian_from_frames(k, t, length, f, f[-1])


def rotation_log(rot: FloatArray) -> FloatArray:
    """Rotation vector (axis * angle, angle in [0, pi]) of a 3x3 rotation matrix.

    Accurate near 0 (uses the skew part) and near pi (uses the symmetric part).
    """
    r = np.asarray(rot, dtype=float)
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) * 0.5
    cos_angle = np.clip((np.trace(r) - 1.0) * 0.5, -1.0, 1.0)
    sin_angle = np.linalg.norm(skew)
    angle = float(np.arctan2(sin_angle, cos_angle))
    if angle < 1e-12:
        return skew.copy()
    if cos_angle > -0.99:
        return skew * (angle / sin_angle)
    # Near pi the skew part vanishes: the axis comes from the symmetric part,
    # (R + R^T)/2 - cos(angle) I = (1 - cos(angle)) a a^T (its dominant column).
    sym = (r + r.T) * 0.5 - cos_angle * np.eye(3)
    col = int(np.argmax(np.diag(sym)))
    axis = sym[:, col] / np.sqrt(max(sym[col, col], 1e-300))
    axis /= np.linalg.norm(axis)
    if np.dot(axis, skew) < 0.0:
        axis = -axis
    return axis * angle


def rotation_exp(rotvec: ArrayLike) -> FloatArray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    w = np.asarray(rotvec, dtype=float).reshape(3)
    angle = float(np.linalg.norm(w))
    kx = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    a = float(sinc(angle))
    b = 0.5 * float(sinc(0.5 * angle)) ** 2
    return np.eye(3) + a * kx + b * (kx @ kx)


def pose(position: ArrayLike, rotvec: ArrayLike | None = None) -> FloatArray:
    """Homogeneous pose from a position [m] and an optional rotation vector [rad]."""
    out = np.eye(4)
    out[:3, 3] = np.asarray(position, dtype=float).reshape(3)
    if rotvec is not None:
        out[:3, :3] = rotation_exp(rotvec)
    return out


def pose_error(actual: FloatArray, goal: FloatArray) -> tuple[float, float]:
    """(position error [m], orientation error [rad]) of ``actual`` against ``goal``.

    The orientation error is the rotation angle of ``R_goal^T @ R_actual`` (DESIGN.md).
    """
    dp = float(np.linalg.norm(actual[:3, 3] - goal[:3, 3]))
    rel = goal[:3, :3].T @ actual[:3, :3]
    cos_angle = np.clip((np.trace(rel) - 1.0) * 0.5, -1.0, 1.0)
    skew = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    angle = float(np.arctan2(0.5 * np.linalg.norm(skew), cos_angle))
    return dp, angle


def twist_error(actual: FloatArray, goal: FloatArray) -> FloatArray:
    """World-frame error twist ``[p_goal - p; log(R_goal R^T)]`` (6,) for a DLS step."""
    out = np.empty(6)
    out[:3] = goal[:3, 3] - actual[:3, 3]
    out[3:] = rotation_log(goal[:3, :3] @ actual[:3, :3].T)
    return out
