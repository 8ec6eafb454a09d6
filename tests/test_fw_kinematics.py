"""Fixed-point kinematics (rm_kin through robomat.firmware.kinematics) against the float
reference (robomat.reference.kinematics), with the bounds of issue 3 section 4.

The C computes with its wire inputs: kappa and tau rounded to Q16.16, the length to Q2.30
(``quantize_kinematics``). The arithmetic is judged against the float reference at those
inputs; the element transform is also judged at the raw float inputs (the rounding of tau,
7.6e-6 rad, is inside its 1e-4 bound).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robomat import _native
from robomat.firmware import kinematics as fk
from robomat.reference import configurations, ik
from robomat.reference import kinematics as kin

Q16 = 1 << 16
Q30 = 1 << 30
THETA_MAX = 0.5

lengths = st.floats(min_value=0.01, max_value=0.2)
twists = st.floats(min_value=-math.pi, max_value=math.pi)
bends = st.one_of(st.just(0.0), st.floats(min_value=-1e-6, max_value=1e-6),
                  st.floats(min_value=-THETA_MAX, max_value=THETA_MAX))


@settings(max_examples=200, deadline=None)
@given(bends, twists, lengths)
def test_element_transform_matches_float(theta, tau, length):
    kappa = theta / length
    got = fk.element_transform(kappa, tau, length)
    for k, t, ln in [(kappa, tau, length), fk.quantize_kinematics(kappa, tau, length)]:
        want = kin.element_transform(float(k), float(t), float(ln))
        assert np.max(np.abs(got[:3, :3] - want[:3, :3])) < 1e-4
        assert np.max(np.abs(got[:3, 3] - want[:3, 3])) < 1e-4 * length
    # The arithmetic itself is far better than the bound (docs/fixed_point.md).
    k, t, ln = fk.quantize_kinematics(kappa, tau, length)
    want = kin.element_transform(float(k), float(t), ln)
    assert np.max(np.abs(got[:3, :3] - want[:3, :3])) < 2e-8
    assert np.max(np.abs(got[:3, 3] - want[:3, 3])) < 2e-8 * length + 1e-9
    assert got[3].tolist() == [0.0, 0.0, 0.0, 1.0]


def test_element_transform_straight_and_tiny_curvature():
    straight = fk.element_transform(0.0, 0.0, 0.05)
    assert np.max(np.abs(straight - kin.element_transform(0.0, 0.0, 0.05))) < 1e-9
    # One LSB of curvature (1.5e-5 /m) must not blow up (no division by kappa).
    tiny = fk.element_transform(1.0 / Q16, 0.25, 0.05)  # 0.25 rad is exact in Q16.16
    assert np.max(np.abs(tiny - kin.element_transform(1.0 / Q16, 0.25, 0.05))) < 1e-8


def test_element_transform_rejects_bad_input():
    with pytest.raises(ValueError, match="length"):
        fk.element_transform(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="length"):
        fk.element_transform(1.0, 0.0, 2.5)
    with pytest.raises(ValueError, match="4 rad"):
        fk.element_transform(100.0, 0.0, 0.05)
    with pytest.raises(ValueError, match="kappa"):
        fk.element_transform(1e6, 0.0, 0.05)


def _chain_error(got, want):
    dp, dw = kin.pose_error(got, want)
    return dp, dw


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=1, max_value=100), lengths, st.integers(0, 2**32 - 1),
       st.booleans())
def test_tip_pose_matches_float(n, length, seed, planar):
    rng = np.random.default_rng(seed)
    kappa = rng.uniform(-THETA_MAX, THETA_MAX, n) / length
    tau = np.zeros(n) if planar else rng.uniform(-math.pi, math.pi, n)
    got = fk.tip_pose(kappa, tau, length)
    k, t, ln = fk.quantize_kinematics(kappa, tau, length)
    dp, dw = _chain_error(got, kin.tip_pose(k, t, ln))
    assert dp < 1e-4 * n * length
    assert dw < 2e-4
    # Rotation stays a rotation.
    r = got[:3, :3]
    assert np.max(np.abs(r.T @ r - np.eye(3))) < 5e-8
    if planar:
        assert abs(got[1, 3]) < 1e-9


@pytest.mark.parametrize("case", ["random", "c"])
def test_tip_pose_ten_thousand_elements(case):
    n, length = 10_000, 0.05
    if case == "random":
        rng = np.random.default_rng(7)
        kappa = rng.uniform(-THETA_MAX, THETA_MAX, n) / length
        tau = rng.uniform(-math.pi, math.pi, n)
    else:
        kappa, tau = configurations.get("c").profile(n, length)
    got = fk.tip_pose(kappa, tau, length)
    k, t, ln = fk.quantize_kinematics(kappa, tau, length)
    dp, dw = _chain_error(got, kin.tip_pose(k, t, ln))
    assert dp < 1e-3 * n * length
    assert dw < 1e-3
    r = got[:3, :3]
    assert np.max(np.abs(r.T @ r - np.eye(3))) < 5e-8  # re-orthonormalised: no drift


@pytest.fixture(scope="module")
def fw():
    mod = _native.load()
    return mod.ffi, mod.lib


def _c_pose(ffi, mat):
    pose = ffi.new("rm_pose_t *")
    for i in range(3):
        for j in range(3):
            pose.r[i][j] = int(round(mat[i, j] * Q30))
        pose.p_q32[i] = int(round(mat[i, 3] * 2**32))
    return pose


def _rotations(seed, count):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.choice([rng.uniform(0, math.pi), rng.uniform(0, 1e-3),
                            math.pi - rng.uniform(0, 1e-3), math.pi])
        out.append((kin.rotation_exp(axis * angle), axis * angle))
    return out


def test_quaternion_and_rotation_log_match_float(fw):
    """Shepperd's quaternion equals ik.pose_to_wire's; the rotation log is the generating
    rotation vector, including small angles and half turns. (The exact vector is the
    reference: kinematics.rotation_log's near-pi branch is off by ~0.8 (pi - angle).)"""
    ffi, lib = fw
    q = ffi.new("q2_30_t[4]")
    w = ffi.new("q4_28_t[3]")
    for rot, ref in _rotations(3, 400):
        mat = np.eye(4)
        mat[:3, :3] = rot
        pose = _c_pose(ffi, mat)
        lib.rm_quat_from_rot(q, pose)
        got = np.array([q[i] for i in range(4)]) / Q30
        want, _ = ik.pose_to_wire(mat)
        assert got[0] >= 0.0
        if want[0] < 1e-4:
            # Near a half turn: judge the rotation itself (ik.pose_to_wire takes the signs of
            # x, y, z from skew terms that vanish there, so its quaternion can be wrong).
            assert np.max(np.abs(ik.pose_from_wire(got, np.zeros(3)) - mat)) < 1e-6
        else:
            assert np.max(np.abs(got - want)) < 1e-8
        angle = lib.rm_rot_log_q28(w, pose) / 2**28
        vec = np.array([w[i] for i in range(3)]) / 2**28
        assert abs(angle - np.linalg.norm(ref)) < 5e-8
        if np.linalg.norm(ref) < math.pi - 1e-6:
            assert np.max(np.abs(vec - ref)) < 5e-8
        else:  # a half turn: +-axis are the same rotation
            assert min(np.max(np.abs(vec - ref)), np.max(np.abs(vec + ref))) < 5e-6


def test_wire_round_trip_reorthonormalises(fw):
    ffi, lib = fw
    wire = ffi.new("rm_wire_pose_t *")
    back = ffi.new("rm_pose_t *")
    for rot, _ in _rotations(5, 50):
        mat = np.eye(4)
        mat[:3, :3] = rot
        mat[:3, 3] = [1.5, -200.0, 0.012345]
        pose = _c_pose(ffi, mat)
        pose.r[0][0] += 3000  # a drifted, slightly non-rigid rotation (3e-6)
        lib.rm_pose_to_wire(wire, pose)
        lib.rm_pose_from_wire(back, wire)
        r = np.array([[back.r[i][j] for j in range(3)] for i in range(3)]) / Q30
        assert np.max(np.abs(r.T @ r - np.eye(3))) < 3e-8
        assert np.max(np.abs(r - rot)) < 1e-5
        p = np.array([back.p_q32[i] for i in range(3)]) / 2**32
        assert np.max(np.abs(p - mat[:3, 3])) <= 0.5 / Q16


def test_pose_composition_matches_float(fw):
    ffi, lib = fw
    rng = np.random.default_rng(11)
    out = ffi.new("rm_pose_t *")
    for _ in range(100):
        a, b = np.eye(4), np.eye(4)
        (a[:3, :3], _), (b[:3, :3], _) = _rotations(int(rng.integers(1 << 30)), 2)
        a[:3, 3] = rng.uniform(-500, 500, 3)
        b[:3, 3] = rng.uniform(-500, 500, 3)
        lib.rm_pose_mul(out, _c_pose(ffi, a), _c_pose(ffi, b))
        got = np.array([[out.r[i][j] for j in range(3)] for i in range(3)]) / Q30
        assert np.max(np.abs(got - (a @ b)[:3, :3])) < 5e-9
        p = np.array([out.p_q32[i] for i in range(3)]) / 2**32
        assert np.max(np.abs(p - (a @ b)[:3, 3])) < 3e-6  # 1e-9 relative at 1 km
