"""Arm forward kinematics against hand-worked poses and an independently built chain."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.config.arm import DEFAULT_POSES, MountConfig
from youbotloc.types import Pose2D
from youbotloc.youbot import kinematics as k
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD

# --- an independent chain: elementary matrices written out, no shared helper --------------


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _tr(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def reference_chain(q: list[float]) -> np.ndarray:
    """The youBot arm from the URDF table in the hardware reference §4.3, typed in again."""
    d = math.radians
    t = _tr(0.143, 0, 0.046)                                   # arm_joint_0 (fixed)
    t = t @ _tr(0.024, 0, 0.096) @ _rz(d(170)) @ _rz(-q[0])   # axis (0, 0, -1)
    t = t @ _tr(0.033, 0, 0.019) @ _ry(d(-65)) @ _ry(q[1])    # axis (0, 1, 0)
    t = t @ _tr(0, 0, 0.155) @ _ry(d(146)) @ _ry(q[2])
    t = t @ _tr(0, 0, 0.135) @ _ry(d(-102.5)) @ _ry(q[3])
    t = t @ _tr(-0.002, 0, 0.130) @ _rz(d(167.5)) @ _rz(-q[4])
    return t


joint_q = st.tuples(*[st.floats(lo, hi, allow_nan=False) for lo, hi in DRIVER_LIMITS_RAD])


def test_candle_pose_puts_link5_straight_above() -> None:
    t = k.forward_kinematics(k.CANDLE_Q)
    assert np.allclose(t[:3, 3], (0.198, 0.0, 0.581), atol=1e-9)
    assert np.allclose(t[:3, :3], np.eye(3), atol=1e-9)


def test_candle_with_169_degrees_is_off_by_one_degree_of_yaw() -> None:
    q = (math.radians(169.0),) + k.CANDLE_Q[1:]
    t = k.forward_kinematics(q)
    assert math.isclose(t[2, 3], 0.581, abs_tol=1e-9)
    yaw = math.atan2(t[1, 0], t[0, 0])
    assert math.isclose(abs(math.degrees(yaw)), 1.0, abs_tol=1e-6)


def test_folded_rest_pose_by_hand() -> None:
    # q = 0: every joint sits at its URDF origin rotation. Joint 1's 170 deg turns the arm
    # plane backwards; worked through by hand with the explicit matrices.
    t = k.forward_kinematics((0.0,) * 5)
    assert np.allclose(t, reference_chain([0.0] * 5), atol=1e-12)
    # the first two offsets rotate with joint 1 (170 deg about z): x = 0.143 + cos(170) * ...
    t2 = k.transform((0.143, 0, 0.046)) @ k.transform((0.024, 0, 0.096), (0, 0, math.radians(170)))
    assert np.allclose(t2[:3, 3], (0.167, 0.0, 0.142))


@settings(max_examples=200, deadline=None)
@given(joint_q)
def test_matches_independent_chain(q: tuple[float, ...]) -> None:
    assert np.allclose(k.forward_kinematics(q), reference_chain(list(q)), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(joint_q, min_size=1, max_size=6))
def test_vectorised_equals_one_by_one(qs: list[tuple[float, ...]]) -> None:
    batch = k.forward_kinematics(np.array(qs))
    assert batch.shape == (len(qs), 4, 4)
    for q, t in zip(qs, batch):
        assert np.allclose(t, k.forward_kinematics(q))


@settings(max_examples=100, deadline=None)
@given(joint_q)
def test_rotation_is_orthonormal_and_links_are_rigid(q: tuple[float, ...]) -> None:
    t = k.forward_kinematics(q)
    r = t[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(r), 1.0, abs_tol=1e-12)
    # joint 5 only spins the palm about its own z: the origin of link 5 does not move
    q2 = list(q)
    q2[4] += 0.7
    assert np.allclose(k.forward_kinematics(q2)[:3, 3], t[:3, 3], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(joint_q, st.integers(0, 4))
def test_finite_difference_matches_joint_axis(q: tuple[float, ...], j: int) -> None:
    """d(p_link5)/dq_j = w_j x (p - p_j) for a revolute joint: check it numerically."""
    h = 1e-6
    qp, qm = list(q), list(q)
    qp[j] += h
    qm[j] -= h
    dp = (k.forward_kinematics(qp)[:3, 3] - k.forward_kinematics(qm)[:3, 3]) / (2 * h)
    # frame of joint j (just after its origin rotation, before its own rotation)
    partial = list(q)
    t = k._ORIGINS[0].copy()
    for i in range(j + 1):
        t = t @ k._ORIGINS[i + 1]
        if i < j:
            joint_axis = k.URDF_CHAIN[i + 1][2]
            assert joint_axis is not None  # entries 1..5 are the revolute joints
            t = t @ k._axis_rotation(joint_axis, np.array(partial[i]))
    axis = t[:3, :3] @ np.asarray(k.URDF_CHAIN[j + 1][2])
    p = k.forward_kinematics(q)[:3, 3]
    assert np.allclose(dp, np.cross(axis, p - t[:3, 3]), atol=1e-6)


def test_default_mount_camera_looks_out_of_the_palm() -> None:
    mount = k.mount_from_config(MountConfig())
    t = k.camera_in_base(k.CANDLE_Q, mount)
    # 0.10 m along link 5's z, i.e. straight up at the candle pose, optical axis up
    assert np.allclose(t[:3, 3], (0.198, 0.0, 0.681), atol=1e-9)
    assert np.allclose(t[:3, 2], (0, 0, 1), atol=1e-9)
    # image "up" (-y of the optical frame) is link 5's -x
    assert np.allclose(-t[:3, 1], (-1, 0, 0), atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(joint_q, st.tuples(*[st.floats(-0.2, 0.2)] * 3), st.tuples(*[st.floats(-3, 3)] * 3))
def test_mount_composes_after_the_chain(q: tuple[float, ...], xyz: tuple[float, ...],
                                        rpy: tuple[float, ...]) -> None:
    mount = k.mount_transform(xyz, rpy)
    t = k.camera_in_base(q, mount)
    assert np.allclose(t, reference_chain(list(q)) @ mount, atol=1e-12)
    # the mount's translation is in link 5's frame
    assert np.allclose(t[:3, 3], (reference_chain(list(q)) @ np.array([*xyz, 1.0]))[:3])


def test_viewing_pose_camera_is_forward_and_level_ish() -> None:
    t = k.camera_in_base(DEFAULT_POSES["viewing"], k.mount_from_config(MountConfig()))
    z = t[:3, 2]
    assert z[0] > 0.9  # looks forward
    assert abs(t[1, 3]) < 0.02 and 0.3 < t[2, 3] < 0.6


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_matrix_to_rpy_inverts_rpy_matrix(r: float, p: float, y: float) -> None:
    got = k.matrix_to_rpy(k.transform((0, 0, 0), (r, p, y)))
    assert np.allclose(k.rpy_matrix(*got), k.rpy_matrix(r, p, y), atol=1e-9)


def test_base_to_camera_2d_moves_pose_to_the_camera() -> None:
    t_base_cam = k.camera_in_base(DEFAULT_POSES["viewing"], k.mount_from_config(MountConfig()))
    cam = k.base_to_camera_2d(Pose2D(1.0, 2.0, math.pi / 2), t_base_cam)
    fwd = t_base_cam[0, 3]
    # base faces +y: the camera is fwd metres further along +y, heading still +y
    assert math.isclose(cam.x, 1.0 - t_base_cam[1, 3], abs_tol=1e-9)
    assert math.isclose(cam.y, 2.0 + fwd, abs_tol=1e-9)
    heading = math.atan2(t_base_cam[1, 2], t_base_cam[0, 2])
    assert math.isclose(cam.yaw, math.pi / 2 + heading, abs_tol=1e-9)



@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-3.14, 3.14),
       st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5))
def test_camera_to_base_2d_inverts_base_to_camera(x: float, y: float, yaw: float,
                                                  q: list[float]) -> None:
    t_bc = k.camera_in_base(q, k.mount_transform((0.01, 0.02, 0.1), (0.0, -0.2, 0.1)))
    if abs(t_bc[2, 2]) > 0.99:  # optical axis vertical: no planar heading
        return
    base = Pose2D(x, y, yaw)
    back = k.camera_to_base_2d(k.base_to_camera_2d(base, t_bc), k.camera_pose_2d(t_bc))
    assert math.hypot(back.x - x, back.y - y) < 1e-9
    assert abs(math.remainder(back.yaw - yaw, 2 * math.pi)) < 1e-9
