"""The simulated mecanum base (``base.plugin: sim``)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from youbotloc.clock import s_to_ns
from youbotloc.errors import SafetyError
from youbotloc.interfaces import BaseDriver
from youbotloc.registry import DeviceContext
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.types import BaseSample, Odometry, WheelState
from youbotloc.youbot import mecanum
from youbotloc.youbot.mecanum import BaseGeometry, OdometryIntegrator, unwrap_int32

log = logging.getLogger(__name__)

#: the fastest twist the simulated base accepts (the youBot's own limits are about 0.8 m/s)
MAX_LINEAR_M_S = 2.0
MAX_ANGULAR_RAD_S = 4.0


def _wrap_int32(v: int) -> int:
    return ((v + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


class SimBase(BaseDriver):
    """The simulated mecanum base: encoder ticks from the true motion, with slip and noise.

    Odometry is integrated from the ticks exactly as the real driver does it, so it drifts
    from the ground truth (``BaseSample.ground_truth``) by the wheels' slip.
    """

    @dataclass(frozen=True)
    class Config(BaseGeometry):
        """``base.params`` of the ``sim`` plugin: the kinematic constants plus:"""

        #: stop when no velocity command came for this long (like the youBot driver)
        command_timeout_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 10.0})
        #: ``true``: odometry starts at the true pose (odom frame = world frame); ``zero``:
        #: at (0, 0, 0) like a real base
        odom_start: Literal["true", "zero"] = "true"

    def __init__(self, config: SimBase.Config | None, ctx: DeviceContext) -> None:
        self.config = config or SimBase.Config()
        self.ctx = ctx
        self.world: SimWorld = get_world(ctx)
        with self.world.lock:
            self.world.base.geometry = self.config
            self.world.base.command_timeout_ns = s_to_ns(self.config.command_timeout_s)
        rng = self.world.rng("base.encoders")
        self._rng = rng
        self._offsets = [int(v) for v in rng.integers(-(1 << 31), (1 << 31) - 1, 4)]
        self._last_raw: list[int] | None = None
        self._acc = [0, 0, 0, 0]
        self._odom = OdometryIntegrator(self.config)

    def read(self) -> BaseSample:
        """Read the encoders now: raw int32 ticks, unwrapped angles, odometry, ground truth."""
        geo = self.config
        sim = self.world.sim
        t = self.ctx.clock.now_ns()
        with self.world.lock:
            angles, vel = self.world.base.wheels(t)
            truth = self.world.base.pose(t)
        t_remote = self.world.remote_clock.from_base(t)
        noise = (self._rng.normal(0.0, sim.encoder_noise_ticks, 4) if sim.encoder_noise_ticks
                 else np.zeros(4))
        raw = [_wrap_int32(int(round(geo.rad_to_ticks(float(angles[i]), i) + noise[i]))
                           + self._offsets[i]) for i in range(4)]
        if self._last_raw is None:
            if self.config.odom_start == "true":
                self._odom.reset(truth)
        else:
            self._acc = [a + unwrap_int32(p, r) for a, p, r in zip(self._acc, self._last_raw, raw)]
        self._last_raw = raw
        wheel_angles = tuple(geo.ticks_to_rad(self._acc[i], i) for i in range(4))
        pose = self._odom.update(wheel_angles)  # type: ignore[arg-type]
        w = tuple(float(v) for v in vel)
        vx, vy, wz = mecanum.forward(w, geo)  # type: ignore[arg-type]
        clock = self.world.remote_clock.name
        return BaseSample(
            wheels=WheelState(t_remote, clock, tuple(raw), wheel_angles, w),  # type: ignore[arg-type]
            odometry=Odometry(t_remote, clock, pose.x, pose.y, pose.yaw, vx, vy, wz),
            ground_truth=truth, ground_truth_t_ns=t, ground_truth_clock=self.ctx.clock.name)

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        """Drive this body twist (m/s, m/s, rad/s); the route stops for good on the first one.

        Raises:
            SafetyError: not finite, or faster than the base can go.
        """
        v = (float(vx), float(vy), float(wz))
        if not all(math.isfinite(c) for c in v):
            raise SafetyError(f"velocity command must be finite, got {v}")
        if math.hypot(v[0], v[1]) > MAX_LINEAR_M_S or abs(v[2]) > MAX_ANGULAR_RAD_S:
            raise SafetyError(f"velocity command {v} exceeds {MAX_LINEAR_M_S} m/s or "
                              f"{MAX_ANGULAR_RAD_S} rad/s")
        with self.world.lock:
            self.world.base.command(*v, self.ctx.clock.now_ns())

    def stop(self) -> None:
        """Stop now: zero velocity (decelerating at the acceleration limit); a base that was
        following its route leaves it for good, as on the first velocity command."""
        with self.world.lock:
            self.world.base.command(0.0, 0.0, 0.0, self.ctx.clock.now_ns())

    def describe(self) -> dict[str, Any]:
        return {"plugin": "SimBase", "route": self.world.sim.route, "seed": self.world.sim.seed,
                "wheel_slip": self.world.sim.wheel_slip}
