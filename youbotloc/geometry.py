"""Planar (SE(2)) and 6-DoF (SE(3)) geometry: one implementation for the whole package.

Conventions: angles in radians, wrapped into ``(-pi, pi]`` (degrees, where a file stores them:
:func:`wrap_deg`, ``(-180, 180]``); a pose ``a ⊕ b`` is ``b`` given in
``a``'s frame expressed in ``a``'s parent frame. Camera transforms ``T_map_cam`` are 4x4, camera
optical frame (x right, y down, z forward) to a map frame whose z axis points up. A camera's
planar pose is its optical centre's x, y and the heading of its optical axis projected on the
floor (the thesis's labels; the same rule as :mod:`youbotloc.youbot.kinematics`).
"""

from __future__ import annotations

import math

import numpy as np

from youbotloc.types import Pose2D


def wrap_angle(a: float) -> float:
    """``a`` wrapped into ``(-pi, pi]``."""
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w == -math.pi else w


def wrap_deg(a_deg: float) -> float:
    """An angle in degrees folded into ``(-180, 180]`` (the dataset's ``yaw_deg``).

    :func:`math.fmod` is exact, so a whole number of degrees stays whole (converting to radians
    and back would not)."""
    y = math.fmod(a_deg, 360.0)
    if y <= -180.0:
        y += 360.0
    elif y > 180.0:
        y -= 360.0
    return y


def wrap_rad(a: np.ndarray | float) -> np.ndarray:
    """:func:`wrap_angle` for arrays: every angle folded into ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


def yaw_error_deg(pred_deg: np.ndarray, true_deg: np.ndarray) -> np.ndarray:
    """|pred - true| the short way round, in degrees, in [0, 180] (thesis eq. 4.3, 4.4): 179 deg
    against -179 deg is 2 deg, not 358."""
    d = np.remainder(np.asarray(pred_deg, np.float64) - np.asarray(true_deg, np.float64), 360.0)
    return np.minimum(d, 360.0 - d)


def position_error_m(pred_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """Euclidean distance per row between (N, 2) arrays, metres (thesis eq. 4.2)."""
    return np.hypot(*(np.asarray(pred_xy, np.float64) - np.asarray(true_xy, np.float64)).T)


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """``a ⊕ b``: the pose ``b`` (given in frame ``a``) expressed in ``a``'s parent frame."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    return Pose2D(a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, wrap_angle(a.yaw + b.yaw))


def inverse(a: Pose2D) -> Pose2D:
    """``⊖a``, so that ``compose(a, inverse(a))`` is the identity."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    return Pose2D(-c * a.x - s * a.y, s * a.x - c * a.y, wrap_angle(-a.yaw))


def planar_to_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """The 4x4 transform of a planar pose (rotation about the map's z axis)."""
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = ((c, -s), (s, c))
    t[:3, 3] = (x, y, z)
    return t


def camera_planar(t_map_cam: np.ndarray) -> Pose2D:
    """Planar pose of a camera: optical centre x, y and the floor heading of its optical axis.

    A camera that looks straight down has no floor heading; its image "up" (-y) is used then.
    """
    t = np.asarray(t_map_cam, np.float64)
    zx, zy = t[0, 2], t[1, 2]
    if math.hypot(zx, zy) < 1e-9:
        zx, zy = -t[0, 1], -t[1, 1]
    return Pose2D(float(t[0, 3]), float(t[1, 3]), wrap_angle(math.atan2(zy, zx)))


def is_rigid(t: np.ndarray, tol: float = 1e-3) -> bool:
    """Is the 4x4 ``t`` a rigid transform (orthonormal rotation with det +1, last row
    0 0 0 1), within ``tol``?"""
    m = np.asarray(t, np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        return False
    r = m[:3, :3]
    return bool(np.abs(r.T @ r - np.eye(3)).max() <= tol and np.linalg.det(r) > 0
                and np.abs(m[3] - (0, 0, 0, 1)).max() <= 1e-9)


def gravity_alignment(up: np.ndarray) -> np.ndarray:
    """The rotation (3x3) that takes the direction ``up`` (in a source frame) to +z, turning
    about the axis ``up x z`` (no twist about z): how 6-DoF poses from a data set whose world
    frame is not z-up are brought to the planar map frame."""
    u = np.asarray(up, np.float64).reshape(3)
    n = float(np.linalg.norm(u))
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"up direction {u.tolist()} is not a finite non-zero vector")
    u = u / n
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    c = float(u @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))
