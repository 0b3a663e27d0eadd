"""Forward kinematics of the youBot arm and the camera on its gripper (reference §4.3).

Pure and vectorised: joint arrays of shape ``(..., 5)`` give transforms of shape ``(..., 4, 4)``.
Angles are driver/URDF joint positions (0 at the calibration end stops; the candle pose is
``CANDLE_Q``). The chain is the URDF's: ``base_link -> arm_link_0 -> ... -> arm_link_5``; the
gripper palm frame equals ``arm_link_5``; the camera is ``T_link5_cam`` further (the mount).

The camera frame is the optical frame: z out of the lens, x right, y down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from youbotloc.config.arm import MountConfig
from youbotloc.geometry import compose, inverse, planar_to_matrix
from youbotloc.types import Pose2D

#: (origin xyz, origin rpy, axis) per URDF joint, base_link first (fixed arm_joint_0).
URDF_CHAIN: tuple[tuple[tuple[float, float, float], tuple[float, float, float],
                        tuple[float, float, float] | None], ...] = (
    ((0.143, 0.0, 0.046), (0.0, 0.0, 0.0), None),
    ((0.024, 0.0, 0.096), (0.0, 0.0, math.radians(170.0)), (0.0, 0.0, -1.0)),
    ((0.033, 0.0, 0.019), (0.0, math.radians(-65.0), 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, 0.155), (0.0, math.radians(146.0), 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, 0.135), (0.0, math.radians(-102.5), 0.0), (0.0, 1.0, 0.0)),
    ((-0.002, 0.0, 0.130), (0.0, 0.0, math.radians(167.5)), (0.0, 0.0, -1.0)),
)

#: Straight up, with the URDF's 170 degrees on joint 1 (arm_link_5 at (0.198, 0, 0.581) m).
CANDLE_Q = (math.radians(170.0), math.radians(65.0), math.radians(-146.0),
            math.radians(102.5), math.radians(167.5))

#: Optical frame (z forward, x right, y down) relative to a body frame (x forward, z up).
OPTICAL_FROM_BODY = np.array([[0.0, 0.0, 1.0, 0.0],
                              [-1.0, 0.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0, 0.0],
                              [0.0, 0.0, 0.0, 1.0]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF rpy (fixed axes X, then Y, then Z): ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def transform(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 homogeneous transform from a translation and URDF rpy."""
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*rpy)
    t[:3, 3] = xyz
    return t


def _axis_rotation(axis: Sequence[float], angles: np.ndarray) -> np.ndarray:
    """Rotations about a unit axis, vectorised over ``angles`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    c = np.cos(angles)[..., None, None]
    s = np.sin(angles)[..., None, None]
    r = np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)
    out = np.zeros(angles.shape + (4, 4))
    out[..., :3, :3] = r
    out[..., 3, 3] = 1.0
    return out


_ORIGINS = tuple(transform(xyz, rpy) for xyz, rpy, _ in URDF_CHAIN)


def forward_kinematics(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """``T_base_link5`` for joint angles ``q`` of shape ``(..., 5)``."""
    qa = np.asarray(q, dtype=float)
    if qa.shape[-1] != 5:
        raise ValueError(f"expected 5 joint angles, got shape {qa.shape}")
    t = np.broadcast_to(_ORIGINS[0], qa.shape[:-1] + (4, 4)).copy()
    for i, (origin, (_, _, axis)) in enumerate(zip(_ORIGINS[1:], URDF_CHAIN[1:])):
        assert axis is not None
        t = t @ origin @ _axis_rotation(axis, qa[..., i])
    return t


def mount_transform(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """``T_link5_cam``: the mount's body frame by xyz/rpy, then the optical convention.

    With ``rpy = 0`` the camera looks along ``arm_link_5``'s +z axis (out of the palm), with
    image "up" towards link 5's -x. ``xyz``/``rpy`` then move and turn that body frame.
    """
    body = transform(xyz, rpy)
    # body frame of the camera: x forward (lens) along link5 +z, z up along link5 -x.
    body_from_link5_z = np.array([[0.0, 0.0, -1.0, 0.0],
                                  [0.0, 1.0, 0.0, 0.0],
                                  [1.0, 0.0, 0.0, 0.0],
                                  [0.0, 0.0, 0.0, 1.0]])
    return body @ body_from_link5_z @ OPTICAL_FROM_BODY


def camera_in_base(q: Sequence[float] | np.ndarray, mount: np.ndarray) -> np.ndarray:
    """``T_base_cam = T_base_link5(q) @ T_link5_cam``."""
    return forward_kinematics(q) @ mount


def base_in_world(pose: Pose2D, z: float = 0.0) -> np.ndarray:
    """``T_world_base`` for a planar base pose (``base_link`` at height ``z``)."""
    return planar_to_matrix(pose.x, pose.y, pose.yaw, z)


def camera_pose_2d(t_world_cam: np.ndarray) -> Pose2D:
    """The camera's planar pose: its origin's x, y and the heading of its optical axis."""
    zx, zy = t_world_cam[0, 2], t_world_cam[1, 2]
    if math.hypot(zx, zy) < 1e-9:  # looking straight up or down: use image "up" instead
        zx, zy = -t_world_cam[0, 1], -t_world_cam[1, 1]
    return Pose2D(float(t_world_cam[0, 3]), float(t_world_cam[1, 3]), math.atan2(zy, zx))


def base_to_camera_2d(pose: Pose2D, t_base_cam: np.ndarray) -> Pose2D:
    """Move a base-centre pose to the camera (the thesis's TF step)."""
    return camera_pose_2d(base_in_world(pose) @ t_base_cam)


def mount_from_config(mount: MountConfig) -> np.ndarray:
    """``T_link5_cam`` from the ``camera_mount:`` section."""
    return mount_transform(mount.xyz, mount.rpy)


def matrix_to_rpy(t: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation (inverse of :func:`rpy_matrix`; pitch in
    ``[-pi/2, pi/2]``)."""
    r = np.asarray(t)[:3, :3]
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-float(r[0, 1]), float(r[1, 1]))
    return roll, pitch, yaw


def camera_to_base_2d(camera: Pose2D, offset: Pose2D) -> Pose2D:
    """The base pose whose camera is at ``camera``, with the camera at ``offset`` in the base
    frame (``offset = camera_pose_2d(T_base_cam)``): the inverse of :func:`base_to_camera_2d`
    in the plane."""
    return compose(camera, inverse(offset))
