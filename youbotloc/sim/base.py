"""The simulated mecanum base (``base.plugin: sim``): one more backend of the real driver.

:class:`SimBase` is a :class:`~youbotloc.drivers.wheelbase.WheelBase`, like the TMCL and EtherCAT
bases, and overrides only the hooks that talk to the hardware: ``_read_raw`` reads the four
simulated controllers (int32 encoder ticks from the true wheel motion with slip, noise and a
random start count; motor rpm; the read stamped on the youBot PC's clock; the true pose
beside it) and ``_send_rpm`` turns the four rpm set-points into the world's wheel motion.
Encoder unwrap, ticks to radians, odometry integration, the velocity limits, the command
timeout and its watchdog are the driver's own code (``WheelBase.read``, ``set_velocity``...).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from youbotloc.clock import s_to_ns
from youbotloc.drivers.wheelbase import Quad, RawWheels, WheelBase, quad
from youbotloc.registry import DeviceContext
from youbotloc.sim import doctor as sim_doctor
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.youbot import mecanum
from youbotloc.youbot.mecanum import BaseGeometry
from youbotloc.youbot.motors import wrap_int32

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)

#: the fastest twist the simulated base accepts (the youBot's own limits are about 0.8 m/s)
MAX_LINEAR_M_S = 2.0
MAX_ANGULAR_RAD_S = 4.0


@dataclass(frozen=True)
class SimBaseConfig(BaseGeometry):
    """``base.params`` of the ``sim`` plugin: the kinematic constants plus:"""

    #: stop when no velocity command came for this long (like the youBot driver)
    command_timeout_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 10.0})
    #: ``true``: odometry starts at the true pose (odom frame = world frame); ``zero``:
    #: at (0, 0, 0) like a real base
    odom_start: Literal["true", "zero"] = "true"

    # the rest of WheelBase's params, fixed for the sim (not keys of base.params)
    @property
    def geometry(self) -> BaseGeometry:
        return self

    @property
    def rate_hz(self) -> float:
        return 100.0

    @property
    def max_linear_m_s(self) -> float:
        return MAX_LINEAR_M_S

    @property
    def max_angular_rad_s(self) -> float:
        return MAX_ANGULAR_RAD_S

    @property
    def fail_on_fault(self) -> bool:
        return False

    @property
    def stop_on_fault(self) -> bool:
        return True


class SimBase(WheelBase[SimBaseConfig]):
    """The simulated mecanum base: encoder ticks from the true motion, with slip and noise.

    Odometry is integrated from the ticks by the real driver (:class:`WheelBase`), so it drifts
    from the ground truth (``BaseSample.ground_truth``) by the wheels' slip.
    """

    Config = SimBaseConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return sim_doctor.sim_checks(kind, spec, cfg)

    def __init__(self, config: SimBaseConfig | None, ctx: DeviceContext) -> None:
        super().__init__(config or SimBaseConfig(), ctx)
        self.world: SimWorld = get_world(ctx)
        with self.world.lock:
            self.world.base.geometry = self.config
            # the simulated controllers' own stop (the driver's command timeout comes first)
            self.world.base.command_timeout_ns = s_to_ns(self.config.command_timeout_s)
        rng = self.world.rng("base.encoders")
        self._rng = rng
        #: the encoders' counts at the world's start (a real base powers on anywhere)
        self._offsets = [int(v) for v in rng.integers(-(1 << 31), (1 << 31) - 1, 4)]
        self._first_read = True

    # -- the hardware hooks -----------------------------------------------------------------

    def _open_backend(self) -> None:
        self._first_read = True  # WheelBase.open restarts odometry: start it at the truth again

    def _close_backend(self) -> None:
        pass

    def _read_raw(self) -> RawWheels:
        """The four simulated controllers now: int32 ticks and motor rpm, stamped on the
        youBot PC's clock, with the true pose on the host clock beside them."""
        geo = self.config
        sim = self.world.sim
        t = self.clock.now_ns()
        with self.world.lock:
            angles, vel = self.world.base.wheels(t)
            truth = self.world.base.pose(t)
        noise = (self._rng.normal(0.0, sim.encoder_noise_ticks, 4) if sim.encoder_noise_ticks
                 else np.zeros(4))
        ticks = quad(wrap_int32(round(geo.rad_to_ticks(float(angles[i]), i) + noise[i])
                                + self._offsets[i]) for i in range(4))
        rpm = quad(round(geo.rad_s_to_rpm(float(vel[i]), i)) for i in range(4))
        if self._first_read:
            self._first_read = False
            if self.config.odom_start == "true":
                self.reset_odometry(truth)
        remote = self.world.remote_clock
        return RawWheels(ticks, rpm, t_ns=remote.from_base(t), clock=remote.name,
                         ground_truth=truth, ground_truth_t_ns=t,
                         ground_truth_clock=self.clock.name)

    def _send_rpm(self, rpm: Quad) -> None:
        """The controllers turn the wheels at ``rpm``: the world follows the body twist those
        wheel speeds make (the exact inverse of :func:`mecanum.inverse`); all zero stops it,
        and a base that was following its route leaves it for good."""
        geo = self.config
        w = (geo.rpm_to_rad_s(rpm[0], 0), geo.rpm_to_rad_s(rpm[1], 1),
             geo.rpm_to_rad_s(rpm[2], 2), geo.rpm_to_rad_s(rpm[3], 3))
        vx, vy, wz = mecanum.forward(w, geo)
        with self.world.lock:
            self.world.base.command(vx, vy * geo.slide_ratio, wz, self.clock.now_ns())

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "plugin": "SimBase", "route": self.world.sim.route,
                "seed": self.world.sim.seed, "wheel_slip": self.world.sim.wheel_slip}
