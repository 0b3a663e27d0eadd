"""The simulated 5-axis arm (``arm.plugin: sim``)."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from youbotloc.errors import ConfigError, SafetyError
from youbotloc.interfaces import ArmDriver
from youbotloc.registry import DeviceContext
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.types import JointState
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD

log = logging.getLogger(__name__)

class SimArm(ArmDriver):
    """The simulated 5-axis arm: joints move toward their targets at a limited speed and never
    leave the driver's joint limits (out-of-range targets are clamped, with a warning)."""

    @dataclass(frozen=True)
    class Config:
        """``arm.params`` of the ``sim`` plugin."""

        #: named pose (``arm_poses``) the arm stands in when the simulated world is made
        start_pose: str = "viewing"
        #: per-joint speed limit, rad/s
        max_speed_rad_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 5.0})
        #: read noise on the joint angles, rad (standard deviation)
        noise_rad: float = field(default=0.0, metadata={"min": 0.0, "max": 0.1})

    def __init__(self, config: SimArm.Config | None, ctx: DeviceContext) -> None:
        self.config = config or SimArm.Config()
        self.ctx = ctx
        self.world: SimWorld = get_world(ctx)
        poses = ctx.config.arm_poses
        if self.config.start_pose not in poses:
            raise ConfigError(f"arm.params.start_pose: unknown pose {self.config.start_pose!r} "
                              f"(arm_poses has: {', '.join(sorted(poses))})")
        # the world put the arm at start_pose when it was made; creating (or re-creating) the
        # driver does not move it
        with self.world.lock:
            self.world.arm.speed = self.config.max_speed_rad_s
        self._rng = self.world.rng("arm.noise")

    def read(self) -> JointState:
        """The joint angles and velocities now, stamped on the youBot PC's clock."""
        t = self.ctx.clock.now_ns()
        with self.world.lock:
            q, dq = self.world.arm.state(t)
        if self.config.noise_rad:
            q = q + self._rng.normal(0.0, self.config.noise_rad, 5)
        return JointState(self.world.remote_clock.from_base(t), self.world.remote_clock.name,
                          tuple(float(v) for v in q), tuple(float(v) for v in dq))

    def command_positions(self, q: Sequence[float]) -> None:
        """Move every joint toward ``q`` (rad) at the speed limit.

        Raises:
            SafetyError: not five finite numbers.
        """
        qs = [float(v) for v in q]
        if len(qs) != 5 or not all(math.isfinite(v) for v in qs):
            raise SafetyError(f"arm command needs 5 finite joint angles, got {list(q)}")
        with self.world.lock:
            self.world.arm.command(qs, self.ctx.clock.now_ns())

    def limits(self) -> Sequence[tuple[float, float]]:
        return DRIVER_LIMITS_RAD

    def stop(self) -> None:
        with self.world.lock:
            self.world.arm.stop(self.ctx.clock.now_ns())

    def describe(self) -> dict[str, Any]:
        return {"plugin": "SimArm", "max_speed_rad_s": self.config.max_speed_rad_s}
