"""Float reference FK and Jacobian against closed forms and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat.reference import kinematics as kin

L = 0.05


def test_straight_beam_tip_is_n_times_l() -> None:
    for n in (1, 7, 1000):
        tip = kin.tip_pose(np.zeros(n), np.zeros(n), L)
        np.testing.assert_allclose(tip[:3, 3], [0.0, 0.0, n * L], atol=1e-12)
        np.testing.assert_allclose(tip[:3, :3], np.eye(3), atol=1e-12)


def test_planar_quarter_circle() -> None:
    # n elements bending pi/2 in total about y: tip at (R, 0, R), tangent along +x.
    n = 12
    radius = n * L / (math.pi / 2)
    tip = kin.tip_pose(np.full(n, 1.0 / radius), np.zeros(n), L)
    np.testing.assert_allclose(tip[:3, 3], [radius, 0.0, radius], atol=1e-12)
    np.testing.assert_allclose(tip[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(tip[:3, 1], [0.0, 1.0, 0.0], atol=1e-12)


def test_single_element_closed_form_and_twist_turns_the_bending_plane() -> None:
    k, t = 4.0, 0.7
    theta = k * L
    ref = np.array([(1 - math.cos(theta)) / k, 0.0, math.sin(theta) / k])
    turned = np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1]])
    np.testing.assert_allclose(kin.element_transform(k, t, L)[:3, 3], turned @ ref, atol=1e-15)
    rot = kin.element_transform(k, 0.0, L)[:3, :3]
    np.testing.assert_allclose(rot, [[math.cos(theta), 0, math.sin(theta)], [0, 1, 0],
                                     [-math.sin(theta), 0, math.cos(theta)]], atol=1e-15)


def test_helix_from_constant_curvature_and_twist() -> None:
    # Constant curvature and twist make a helix: every element's transform is the same T, so
    # the frames are powers of T and the tip points all lie on one circular cylinder whose
    # axis is the screw axis of T (Chasles). Check F_n = T^n and equal spacing on that axis.
    n, k, t = 40, 6.0, 0.3
    frames = kin.frames(np.full(n, k), np.full(n, t), L)
    T = kin.element_transform(k, t, L)
    np.testing.assert_allclose(frames[-1], np.linalg.matrix_power(T, n), atol=1e-10)
    axis = kin.rotation_log(T[:3, :3])
    axis /= np.linalg.norm(axis)
    heights = frames[:, :3, 3] @ axis
    steps = np.diff(heights)
    np.testing.assert_allclose(steps, steps[0], atol=1e-12)
    assert steps[0] > 0.0
    # Projected on the plane normal to the axis the points lie on one circle: every three
    # consecutive ones have the same circumradius.
    flat = frames[:, :3, 3] - np.outer(heights, axis)
    a = np.linalg.norm(flat[1:-1] - flat[:-2], axis=1)
    b = np.linalg.norm(flat[2:] - flat[1:-1], axis=1)
    c = np.linalg.norm(flat[2:] - flat[:-2], axis=1)
    area2 = np.linalg.norm(np.cross(flat[1:-1] - flat[:-2], flat[2:] - flat[:-2]), axis=1)
    radius = a * b * c / (2 * area2)
    np.testing.assert_allclose(radius, radius[0], rtol=1e-9)
    assert radius[0] > 0.0


def test_fk_is_smooth_across_zero_curvature() -> None:
    kappas = np.array([-1e-3, -1e-9, -1e-300, 0.0, 1e-300, 1e-9, 1e-3])
    tips = np.array([kin.element_transform(k, 0.4, L)[:3, 3] for k in kappas])
    # x is first order in kappa (x = kappa l^2 / 2): check the slope, not only continuity.
    slope = tips[:, 0] / np.where(kappas == 0, 1.0, kappas)
    np.testing.assert_allclose(slope[[0, 1, 5, 6]] / math.cos(0.4), L * L / 2, rtol=1e-6)
    np.testing.assert_allclose(tips[3], [0.0, 0.0, L], atol=0.0)
    np.testing.assert_allclose(tips[:, 2], L, rtol=1e-6)


def test_frames_agree_with_a_sequential_product() -> None:
    rng = np.random.default_rng(3)
    n = 301
    k, t = rng.uniform(-10, 10, n), rng.uniform(-3, 3, n)
    seq = [np.eye(4)]
    for T in kin.element_transforms(k, t, L):
        seq.append(seq[-1] @ T)
    np.testing.assert_allclose(kin.frames(k, t, L), np.array(seq), atol=1e-12)
    np.testing.assert_allclose(kin.tip_pose(k, t, L), seq[-1], atol=1e-12)


def _fd_jacobian(k: np.ndarray, t: np.ndarray, h: float = 1e-6) -> np.ndarray:
    base = kin.tip_pose(k, t, L)
    cols = []
    for i in range(len(k)):
        for which in (0, 1):
            kp, tp, km, tm = k.copy(), t.copy(), k.copy(), t.copy()
            if which == 0:
                kp[i] += h
                km[i] -= h
            else:
                tp[i] += h
                tm[i] -= h
            plus, minus = kin.tip_pose(kp, tp, L), kin.tip_pose(km, tm, L)
            col = np.empty(6)
            col[:3] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            col[3:] = kin.rotation_log(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
            cols.append(col)
    del base
    return np.array(cols).T


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2**32 - 1), st.booleans())
def test_jacobian_matches_finite_differences(n: int, seed: int, tiny: bool) -> None:
    rng = np.random.default_rng(seed)
    k = rng.uniform(-10, 10, n)
    if tiny:
        k[rng.integers(0, n)] = 0.0
        k[rng.integers(0, n)] = 1e-7
    t = rng.uniform(-math.pi, math.pi, n)
    jac = kin.jacobian(k, t, L)
    assert jac.shape == (6, 2 * n)
    np.testing.assert_allclose(jac, _fd_jacobian(k, t), atol=1e-7)


def test_rotation_log_exp_round_trip_near_pi_and_zero() -> None:
    for w in ([0, 0, 0], [1e-9, 0, 0], [0.3, -0.2, 0.1], [math.pi - 1e-7, 0, 0],
              [0, 2.0, 2.2]):
        rot = kin.rotation_exp(w)
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        back = kin.rotation_log(rot)
        np.testing.assert_allclose(kin.rotation_exp(back), rot, atol=1e-9)


def test_pose_error_is_angle_of_relative_rotation() -> None:
    goal = kin.pose([0.1, 0.2, 0.3], [0.0, 0.0, 0.5])
    actual = kin.pose([0.1, 0.2, 0.35], [0.0, 0.0, 0.8])
    dp, dw = kin.pose_error(actual, goal)
    assert dp == pytest.approx(0.05)
    assert dw == pytest.approx(0.3)


def test_profile_shape_mismatch_is_rejected() -> None:
    with pytest.raises(ValueError, match="shapes"):
        kin.tip_pose(np.zeros(3), np.zeros(4), L)


def test_rotation_log_and_wire_quaternion_at_half_turns() -> None:
    from robomat.reference import ik

    rng = np.random.default_rng(5)
    for k in range(400):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.pi - rng.uniform(0.0, 0.3) if k % 2 else math.pi
        rot = kin.rotation_exp(axis * angle)
        np.testing.assert_allclose(kin.rotation_exp(kin.rotation_log(rot)), rot, atol=1e-9)
        pose = np.eye(4)
        pose[:3, :3] = rot
        quat, _ = ik.pose_to_wire(pose)
        assert quat[0] >= 0.0
        np.testing.assert_allclose(ik.pose_from_wire(quat, np.zeros(3))[:3, :3], rot,
                                   atol=1e-9)
