"""The simulated 5-axis arm (``arm.plugin: sim``): one more backend of the real arm driver.

:class:`SimArm` is a :class:`~youbotloc.drivers.jointarm.JointArm`, like the TMCL and EtherCAT
arms, and overrides only the hooks that talk to the hardware: ``_read_raw`` reads the five
simulated controllers (encoder ticks and motor rpm from the world's joint motion, through
the reference's conversion, stamped on the youBot PC's clock), ``_send_ticks`` hands the
position set-points to the world, ``_hold`` stops the joints where they are and
``_read_calibrated`` reports the calibrated flag (always set). Ticks to radians, the
calibration check, the motor flags and the hard tick-limit check of every set-point are the
driver's own code.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from youbotloc.drivers.jointarm import JointArm, RawJoints
from youbotloc.errors import ConfigError
from youbotloc.registry import DeviceContext
from youbotloc.sim import doctor as sim_doctor
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.youbot import motors
from youbotloc.youbot.limits import GEAR_RATIOS, INVERTED, TICK_LIMITS

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimArmConfig:
    """``arm.params`` of the ``sim`` plugin."""

    #: named pose (``arm_poses``) the arm stands in when the simulated world is made
    start_pose: str = "viewing"
    #: per-joint speed limit, rad/s
    max_speed_rad_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 5.0})
    #: read noise on the joint angles, rad (standard deviation)
    noise_rad: float = field(default=0.0, metadata={"min": 0.0, "max": 0.1})

    # the rest of JointArm's params: the reference's youBot arm (not keys of arm.params)
    @property
    def gear_ratios(self) -> tuple[float, ...]:
        return GEAR_RATIOS

    @property
    def inverted(self) -> tuple[bool, ...]:
        return INVERTED

    @property
    def offsets_rad(self) -> tuple[float, ...]:
        return (0.0,) * 5

    @property
    def tick_limits(self) -> tuple[tuple[int, int], ...]:
        return TICK_LIMITS

    @property
    def ticks_per_round(self) -> int:
        return motors.TICKS_PER_ROUND


class SimArm(JointArm[SimArmConfig]):
    """The simulated 5-axis arm: joints move toward their targets at a limited speed; the
    driver refuses set-points outside the joints' tick limits (``SafetyError``), like on the
    real arm, and the world clamps anything else into them.

    The simulated controllers are always there, so the driver is open from the start (and can
    be closed and opened again like any other).
    """

    Config = SimArmConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return sim_doctor.sim_checks(kind, spec, cfg)

    def __init__(self, config: SimArmConfig | None, ctx: DeviceContext) -> None:
        cfg = config or SimArmConfig()
        poses = ctx.config.arm_poses
        if cfg.start_pose not in poses:
            raise ConfigError(f"arm.params.start_pose: unknown pose {cfg.start_pose!r} "
                              f"(arm_poses has: {', '.join(sorted(poses))})")
        super().__init__(cfg, ctx)
        self.world: SimWorld = get_world(ctx)
        # the world put the arm at start_pose when it was made; creating (or re-creating) the
        # driver does not move it
        with self.world.lock:
            self.world.arm.speed = cfg.max_speed_rad_s
        self._rng = self.world.rng("arm.noise")
        self.open()

    # -- the hardware hooks -----------------------------------------------------------------

    def _open_backend(self) -> None:
        pass

    def _close_backend(self) -> None:
        pass

    def _read_raw(self) -> RawJoints:
        """The five simulated controllers now: encoder ticks and motor rpm (reference §2.3),
        stamped on the youBot PC's clock."""
        t = self.clock.now_ns()
        with self.world.lock:
            q, dq = self.world.arm.state(t)
        if self.config.noise_rad:
            q = q + self._rng.normal(0.0, self.config.noise_rad, 5)
        c = self.config
        ticks = tuple(self.rad_to_ticks(j, float(q[j])) for j in range(5))
        rpm = tuple(round(motors.rad_s_to_rpm(float(dq[j]), c.gear_ratios[j], c.inverted[j]))
                    for j in range(5))
        remote = self.world.remote_clock
        return RawJoints(ticks, rpm, t_ns=remote.from_base(t), clock=remote.name)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        q = [self.ticks_to_rad(j, int(v)) for j, v in enumerate(ticks)]
        with self.world.lock:
            self.world.arm.command(q, self.clock.now_ns())

    def _hold(self, ticks: Sequence[int]) -> None:
        """Stop every joint where it truly is (the read's noise is not a set-point)."""
        with self.world.lock:
            self.world.arm.stop(self.clock.now_ns())

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        return (True,) * 5

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "plugin": "SimArm",
                "max_speed_rad_s": self.config.max_speed_rad_s}
