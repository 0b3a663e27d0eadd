"""The ``arm_poses:``, ``arm_safety:`` and ``camera_mount:`` sections."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Joints5 = tuple[float, float, float, float, float]

#: Named poses in driver/URDF joint angles (rad). ``candle`` is straight up (reference §4.3);
#: ``rest`` is folded near the calibration stops; ``viewing`` puts the camera about 0.41 m
#: above ``base_link``, looking forward and 6 degrees down (with the default mount).
DEFAULT_POSES: dict[str, Joints5] = {
    "viewing": (2.9496, 0.65, -1.85, 3.25, 2.9234),
    "candle": (2.9496, 1.1345, -2.5482, 1.7890, 2.9234),
    "rest": (0.11, 0.11, -0.12, 0.12, 0.21),
}


@dataclass(frozen=True)
class ArmSafetyConfig:
    """Limits for ``arm-pose go`` and the pose guard.

    Every target must lie inside the joint limits shrunk by ``margin_rad`` on both sides. The
    limits are the intersection of what the arm driver enforces (its tick limits, by default
    the reference's driver values) and the table named by ``limits`` (``driver``: the
    ``youbot-manipulator.cfg`` tick limits, ``urdf``: ``limits.urdf.xacro``), or ``limits_rad``
    (five ``[lower, upper]`` pairs, radians) when given.
    """

    margin_rad: float = field(default=0.05, metadata={"min": 0.0, "max": 0.5})
    max_speed_rad_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 3.0})
    max_accel_rad_s2: float = field(default=1.0, metadata={"gt": 0.0, "max": 20.0})
    tolerance_rad: float = field(default=0.02, metadata={"gt": 0.0, "max": 0.5})
    move_timeout_s: float = field(default=30.0, metadata={"gt": 0.0, "max": 600.0})
    #: a joint further than this from its commanded trajectory aborts the move (0: no check).
    max_tracking_error_rad: float = field(default=0.5, metadata={"min": 0.0, "max": 6.3})
    command_rate_hz: float = field(default=50.0, metadata={"gt": 0.0, "max": 1000.0})
    limits: Literal["driver", "urdf"] = "driver"
    limits_rad: tuple[tuple[float, float], ...] | None = field(
        default=None, metadata={"min_len": 5, "max_len": 5})

    def validate(self) -> None:
        if self.limits_rad is not None:
            for i, (lo, hi) in enumerate(self.limits_rad):
                if not lo < hi:
                    raise ValueError(f"limits_rad[{i}]: lower {lo} must be below upper {hi}")


@dataclass(frozen=True)
class MountConfig:
    """The camera's pose on the gripper, ``T_link5_cam`` (the 3D-printed link).

    ``xyz`` in metres; ``rpy`` roll, pitch, yaw in radians (URDF convention, fixed axes XYZ).
    The camera frame is the optical frame: z forward out of the lens, x right, y down.
    """

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.10)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
