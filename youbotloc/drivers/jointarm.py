"""The joint-arm framework: what every youBot arm driver does once, whatever the bus.

The arm's five joints are five motor controllers (EtherCAT slaves 5-9 on the youBot, reference
§4.1). :class:`JointArm` does the shared work once: ticks to driver/URDF radians with each
joint's gear ratio, inversion and calibration offset (reference §2.3), rpm to rad/s, stamping
each read on the host clock, the calibrated state, motor error flags, and a last hard check of
every set-point against the joints' tick limits (nothing is sent if one joint is out). A
backend implements five hooks: ``_open_backend``, ``_close_backend``, ``_read_raw``,
``_send_ticks`` and ``_read_calibrated``.

The backends are their own modules, each holding an axis group of :mod:`youbotloc.drivers.axes`
for its bus: :mod:`youbotloc.drivers.tmcl_arm` (``tmcl_serial``, ``tmcl_can``) and
:mod:`youbotloc.drivers.ethercat_arm` (``ethercat``). The simulated arm
(:class:`youbotloc.sim.arm.SimArm`) is one more backend of the same class.

Safe motion (limits with margin, speed-limited synchronised trajectories, timeouts, Ctrl-C)
is :mod:`youbotloc.arm_pose.motion`'s job; these drivers only move bytes and convert units.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from youbotloc.clock import Clock
from youbotloc.errors import DeviceIOError, SafetyError
from youbotloc.interfaces import ArmDriver
from youbotloc.registry import DeviceContext
from youbotloc.types import JointState
from youbotloc.youbot import motors
from youbotloc.youbot.limits import (
    GEAR_RATIOS,
    INVERTED,
    TICK_LIMITS,
    joint_name,
    tick_limits_to_rad,
)
from youbotloc.youbot.motors import FAULT_MASK, TICKS_PER_ROUND, fault_names

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RawJoints:
    """One backend read: encoder ticks, motor rpm, error flags; ``t_ns`` if the backend
    knows the read time better than the midpoint of ``_read_raw`` (EtherCAT: the receive),
    on the host clock or on ``clock`` when the backend stamps on another one (the sim)."""

    ticks: tuple[int, ...]
    rpm: tuple[int, ...]
    flags: tuple[int, ...] = (0, 0, 0, 0, 0)
    t_ns: int | None = None
    clock: str | None = None


def need_five(name: str, value: Sequence[Any]) -> None:
    """``ValueError`` unless the config's ``name`` has one value per joint."""
    if len(value) != 5:
        raise ValueError(f"{name}: needs 5 values (one per joint), got {len(value)}")


@dataclass(frozen=True)
class ArmJointsConfig:
    """Params every arm backend shares; defaults are ``youbot-manipulator.cfg`` (reference §4.1).

    ``offsets_rad`` is added to each converted angle (a calibration offset: the driver angle
    of the encoder's zero). ``tick_limits`` are the ``[lower, upper]`` limits of the encoder
    reading, as in the cfg file (an inverted joint's angle range is their negation).
    ``max_speed_rad_s`` caps the controllers' own positioning speed where the transport
    allows it (TMCL axis parameter 4); ``None`` uses 1.2 times ``arm_safety.max_speed_rad_s``
    so the firmware is a backstop above the planned speed.
    """

    gear_ratios: tuple[float, ...] = GEAR_RATIOS
    inverted: tuple[bool, ...] = INVERTED
    offsets_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    tick_limits: tuple[tuple[int, int], ...] = TICK_LIMITS
    ticks_per_round: int = field(default=TICKS_PER_ROUND, metadata={"min": 1})
    max_speed_rad_s: float | None = field(default=None, metadata={"gt": 0.0, "max": 6.0})

    def validate(self) -> None:
        for name in ("gear_ratios", "inverted", "offsets_rad", "tick_limits"):
            need_five(name, getattr(self, name))
        for j, g in enumerate(self.gear_ratios):
            if not g > 0:
                raise ValueError(f"gear_ratios[{j}]: must be > 0, got {g}")
        for j, (lo, hi) in enumerate(self.tick_limits):
            if not lo < hi:
                raise ValueError(f"tick_limits[{j}]: lower {lo} must be below upper {hi}")


class ArmParams(Protocol):
    """The params :class:`JointArm` reads (:class:`ArmJointsConfig` has them all)."""

    @property
    def gear_ratios(self) -> tuple[float, ...]: ...
    @property
    def inverted(self) -> tuple[bool, ...]: ...
    @property
    def offsets_rad(self) -> tuple[float, ...]: ...
    @property
    def tick_limits(self) -> tuple[tuple[int, int], ...]: ...
    @property
    def ticks_per_round(self) -> int: ...
    @property
    def max_speed_rad_s(self) -> float | None: ...


C = TypeVar("C", bound=ArmParams)


class JointArm(ArmDriver, Generic[C]):
    """The shared part of the hardware arm drivers (see the module docstring); generic over
    its config (``JointArm[EthercatArmConfig]``)."""

    Config: ClassVar[type[Any]] = ArmJointsConfig

    def __init__(self, config: C, ctx: DeviceContext) -> None:
        self.config: C = config
        self.ctx = ctx
        self.clock: Clock = ctx.clock
        self._open = False
        self._calibrated: tuple[bool, ...] = (False,) * 5
        self._reported_faults: tuple[int, ...] = (0,) * 5

    # -- hooks ------------------------------------------------------------------------------

    def _open_backend(self) -> None:
        raise NotImplementedError

    def _close_backend(self) -> None:
        raise NotImplementedError

    def _read_raw(self) -> RawJoints:
        raise NotImplementedError

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        raise NotImplementedError

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        raise NotImplementedError

    def _hold(self, ticks: Sequence[int]) -> None:
        """Hold these positions (``stop``); default: send them as set-points."""
        self._send_ticks(ticks)

    # -- units ------------------------------------------------------------------------------

    def ticks_to_rad(self, j: int, ticks: int) -> float:
        """Encoder ticks of joint ``j`` to its driver angle (gear, inversion, offset)."""
        c = self.config
        return (motors.ticks_to_rad(ticks, c.gear_ratios[j], c.inverted[j], c.ticks_per_round)
                + c.offsets_rad[j])

    def rad_to_ticks(self, j: int, angle: float) -> int:
        """Joint ``j``'s driver angle to the encoder set-point."""
        c = self.config
        return motors.rad_to_ticks(angle - c.offsets_rad[j], c.gear_ratios[j], c.inverted[j],
                                   c.ticks_per_round)

    def rpm_to_rad_s(self, j: int, rpm: float) -> float:
        c = self.config
        return motors.rpm_to_rad_s(rpm, c.gear_ratios[j], c.inverted[j])

    def rad_s_to_rpm(self, j: int, w: float) -> int:
        """A speed magnitude at the joint to motor rpm (always positive, at least 1)."""
        return max(1, round(motors.rad_s_to_rpm(abs(w), self.config.gear_ratios[j])))

    def limits(self) -> Sequence[tuple[float, float]]:
        """The tick limits in radians (inverted joints swap ends; offsets applied)."""
        c = self.config
        return tick_limits_to_rad(c.tick_limits, c.gear_ratios, c.inverted, c.offsets_rad,
                                  c.ticks_per_round)

    def firmware_speed_rad_s(self) -> float:
        if self.config.max_speed_rad_s is not None:
            return self.config.max_speed_rad_s
        return 1.2 * self.ctx.config.arm_safety.max_speed_rad_s

    # -- device -----------------------------------------------------------------------------

    def open(self) -> None:
        if self._open:
            return
        self._open_backend()
        self._open = True
        try:
            raw = self._read_raw()
            self._calibrated = tuple(self._read_calibrated(raw))
        except Exception:
            self.close()
            raise
        if not all(self._calibrated):
            off = [joint_name(j) for j, ok in enumerate(self._calibrated) if not ok]
            log.warning("arm not calibrated (%s): it will not be moved", ", ".join(off))

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        self._close_backend()

    def _check_open(self) -> None:
        if not self._open:
            raise DeviceIOError(f"{type(self).__name__} is not open")

    def read(self) -> JointState:
        """Read the five joints once, stamped on the host clock."""
        self._check_open()
        t0 = self.clock.now_ns()
        raw = self._read_raw()
        t1 = self.clock.now_ns()
        t = raw.t_ns if raw.t_ns is not None else (t0 + t1) // 2
        q = tuple(self.ticks_to_rad(j, int(v)) for j, v in enumerate(raw.ticks))
        w = tuple(self.rpm_to_rad_s(j, float(v)) for j, v in enumerate(raw.rpm))
        flags = tuple(int(f) & 0xFFFFFFFF for f in raw.flags)
        self._log_faults(flags)
        return JointState(t, raw.clock or self.clock.name, q, w, flags, all(self._calibrated))

    def _log_faults(self, flags: tuple[int, ...]) -> None:
        faults = tuple(f & FAULT_MASK for f in flags)
        if faults != self._reported_faults:
            for j, f in enumerate(faults):
                if f and f != self._reported_faults[j]:
                    log.warning("%s: motor error flags %s", joint_name(j),
                                ", ".join(fault_names(f)))
            self._reported_faults = faults

    def is_calibrated(self) -> bool:
        """Ask the controllers again (not the state cached at open)."""
        self._check_open()
        self._calibrated = tuple(self._read_calibrated(None))
        return all(self._calibrated)

    def command_positions(self, q: Sequence[float]) -> None:
        """One position set-point per joint (radians), after a hard tick-limit check.

        Raises:
            SafetyError: the arm is not calibrated or a set-point lies outside its joint's
                tick limits; nothing is sent to any joint.
        """
        self._check_open()
        if len(q) != 5:
            raise SafetyError(f"expected 5 joint angles, got {len(q)}")
        if not all(self._calibrated):
            raise SafetyError("the arm is not calibrated: refusing to send set-points")
        ticks = []
        for j, angle in enumerate(q):
            a = float(angle)
            if not math.isfinite(a):
                raise SafetyError(f"{joint_name(j)}: set-point {a} is not finite")
            t = self.rad_to_ticks(j, a)
            lo_t, hi_t = self.config.tick_limits[j]  # encoder ticks, inversion included
            if not lo_t <= t <= hi_t:
                raise SafetyError(f"{joint_name(j)}: set-point {a:.4f} rad = {t} ticks is "
                                  f"outside the tick limits [{lo_t}, {hi_t}]")
            ticks.append(t)
        self._send_ticks(ticks)

    def stop(self) -> None:
        """Hold every joint where it is now."""
        self._check_open()
        raw = self._read_raw()
        self._hold([int(t) for t in raw.ticks])

    def describe(self) -> dict[str, Any]:
        return {"plugin": type(self).__name__, "calibrated": list(self._calibrated),
                "limits_rad": [list(x) for x in self.limits()]}
