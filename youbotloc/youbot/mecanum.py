"""youBot mecanum base kinematics (reference §1.3-1.5), pure functions.

Wheel order is LF, RF, LB, RB; X forward, Y left, yaw counter-clockwise. Defaults are the
driver's ``youbot-base.cfg`` values; the URDF disagrees (radius 0.05, wheelbase 0.456, track
0.316), so every constant is a parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from youbotloc.types import Pose2D
from youbotloc.youbot import motors

WHEEL_RADIUS_M = 0.0475
WHEELBASE_M = 0.47  # LengthBetweenFrontAndRearWheels
TRACK_M = 0.3  # LengthBetweenFrontWheels
GEAR_RATIO = 364 / 9405
ENCODER_TICKS_PER_ROUND = motors.TICKS_PER_ROUND


@dataclass(frozen=True)
class BaseGeometry:
    """The base's kinematic constants (``params`` of every base plugin)."""

    wheel_radius_m: float = field(default=WHEEL_RADIUS_M, metadata={"gt": 0.0, "max": 1.0})
    wheelbase_m: float = field(default=WHEELBASE_M, metadata={"gt": 0.0, "max": 5.0})
    track_m: float = field(default=TRACK_M, metadata={"gt": 0.0, "max": 5.0})
    slide_ratio: float = field(default=1.0, metadata={"gt": 0.0, "max": 10.0})
    gear_ratio: float = field(default=GEAR_RATIO, metadata={"gt": 0.0, "max": 1.0})
    ticks_per_round: int = field(default=ENCODER_TICKS_PER_ROUND, metadata={"min": 1})
    #: per wheel LF, RF, LB, RB (``InverseMovementDirection``)
    inverted: tuple[bool, bool, bool, bool] = (False, False, False, False)

    @property
    def half_sum(self) -> float:
        """``g = L/2 + W/2`` (0.385 m with the driver's values)."""
        return self.wheelbase_m / 2 + self.track_m / 2

    def ticks_to_rad(self, ticks: float, wheel: int = 0) -> float:
        """Encoder ticks of ``wheel`` to its angle (:func:`motors.ticks_to_rad`)."""
        return motors.ticks_to_rad(ticks, self.gear_ratio, self.inverted[wheel],
                                   self.ticks_per_round)

    def rad_to_ticks(self, angle: float, wheel: int = 0) -> float:
        """The exact inverse of :meth:`ticks_to_rad` (unrounded)."""
        return motors.rad_to_ticks_float(angle, self.gear_ratio, self.inverted[wheel],
                                         self.ticks_per_round)

    def rpm_to_rad_s(self, motor_rpm: float, wheel: int = 0) -> float:
        return motors.rpm_to_rad_s(motor_rpm, self.gear_ratio, self.inverted[wheel])

    def rad_s_to_rpm(self, w: float, wheel: int = 0) -> float:
        """The exact inverse of :meth:`rpm_to_rad_s`; the set-point is its ``round``."""
        return motors.rad_s_to_rpm(w, self.gear_ratio, self.inverted[wheel])


DEFAULT_GEOMETRY = BaseGeometry()


def inverse(vx: float, vy: float, wz: float,
            geo: BaseGeometry = DEFAULT_GEOMETRY) -> tuple[float, float, float, float]:
    """Body twist (m/s, m/s, rad/s) to wheel angular velocities (rad/s), LF RF LB RB."""
    r = geo.wheel_radius_m
    wx = vx / r
    wy = vy / (r * geo.slide_ratio)
    wt = (geo.wheelbase_m + geo.track_m) / (2.0 * r) * wz
    return (-wx + wy + wt, wx + wy + wt, -wx - wy + wt, wx - wy + wt)


def forward(w: tuple[float, float, float, float] | np.ndarray,
            geo: BaseGeometry = DEFAULT_GEOMETRY) -> tuple[float, float, float]:
    """Wheel angular velocities (or angle increments) to body twist (or body displacement)."""
    w0, w1, w2, w3 = (float(v) for v in w)
    k = geo.wheel_radius_m / 4.0
    vx = (-w0 + w1 - w2 + w3) * k
    vy = (w0 + w1 - w2 - w3) * k
    wz = (w0 + w1 + w2 + w3) * k / geo.half_sum
    return vx, vy, wz


class OdometryIntegrator:
    """youbot_driver's ``wheelPositionsToCartesianPosition``: theta first, then the new theta
    rotates the body step. The first call only stores the wheel angles."""

    def __init__(self, geo: BaseGeometry = DEFAULT_GEOMETRY) -> None:
        self.geo = geo
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0
        self._last: tuple[float, ...] | None = None

    def reset(self, pose: Pose2D | None = None) -> None:
        self._last = None
        self.x, self.y, self.yaw = (pose.x, pose.y, pose.yaw) if pose else (0.0, 0.0, 0.0)

    def update(self, wheel_angles: tuple[float, float, float, float]) -> Pose2D:
        """Feed the unwrapped wheel angles (rad); returns the integrated pose."""
        if self._last is None:
            self._last = tuple(wheel_angles)
            return Pose2D(self.x, self.y, self.yaw)
        d = [a - b for a, b in zip(wheel_angles, self._last)]
        self._last = tuple(wheel_angles)
        dx, dy, dth = forward((d[0], d[1], d[2], d[3]), self.geo)
        self.yaw += dth
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += dx * c - dy * s
        self.y += dx * s + dy * c
        return Pose2D(self.x, self.y, self.yaw)

