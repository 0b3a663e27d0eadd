"""youBot arm drivers on the real motor controllers: TMCL over serial or CAN, and EtherCAT.

The arm's five joints are five motor controllers (EtherCAT slaves 5-9 on the youBot, reference
§4.1). :class:`JointArm` does the shared work once: ticks to driver/URDF radians with each
joint's gear ratio, inversion and calibration offset (reference §2.3), rpm to rad/s, stamping
each read on the host clock, the calibrated state, motor error flags, and a last hard check of
every set-point against the joints' tick limits (nothing is sent if one joint is out). A
backend implements five hooks: ``_open_backend``, ``_close_backend``, ``_read_raw``,
``_send_ticks`` and ``_read_calibrated``.

Safe motion (limits with margin, speed-limited synchronised trajectories, timeouts, Ctrl-C)
is :mod:`youbotloc.arm_pose.motion`'s job; these drivers only move bytes and convert units.

Plugins (``arm: {plugin: NAME, params: ...}``):

* ``tmcl_serial`` (:class:`TmclSerialArm`): ``transport: {port, baudrate, ...}``;
  ``modules`` / ``motors`` per joint (default five single-axis modules at addresses 1..5,
  motor 0; for one 5-axis module use ``modules: [1, 1, 1, 1, 1]``, ``motors: [0, 1, 2, 3, 4]``);
* ``tmcl_can`` (:class:`TmclCanArm`): ``transport: {interface, channel, host_id, module_ids}``;
* ``ethercat`` (:class:`EthercatArm`): ``transport: {interface, cycle_hz, ...}``, ``slaves``
  (default 5..9) and the accepted slave names (``TMCM-KR-841``, ``TMCM-1610``).

Calibrated state: over TMCL it is global parameter bank 2 index 16 on each joint's module
(youbot_driver's flag, set after the end-stop calibration). pysoem offers no TMCL mailbox, so
over EtherCAT a joint counts as calibrated when it reports ``INITIALIZED`` and its encoder lies
within its tick limits or at the calibration stop (0 ticks). That is weaker than the flag: an
encoder zeroes at power-on, so an arm powered on *at* its stops reads as calibrated, while one
powered on elsewhere reads outside its range once it moves towards the stops. Calibrate with
youbot_driver first; ``calibration_check: assume`` trusts the arm.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Literal, Protocol, TypeVar

from youbotloc.clock import Clock, MonotonicClock
from youbotloc.drivers.ethercat import (
    ARM_SLAVE_NAMES,
    ControllerMode,
    EthercatConfig,
    EthercatMaster,
    SlaveOutput,
    open_shared_slaves,
    pysoem_missing,
    wait_first_cycle,
)
from youbotloc.drivers.tmcl import (
    CALIBRATED_FLAG_INDEX,
    USER_VARIABLE_BANK,
    AxisParam,
    Command,
    MvpType,
)
from youbotloc.drivers.transport import CanTransportConfig, SerialTransportConfig, TmclTransport
from youbotloc.errors import DeviceIOError, SafetyError
from youbotloc.interfaces import ArmDriver
from youbotloc.types import JointState
from youbotloc.youbot import motors
from youbotloc.youbot.limits import (
    GEAR_RATIOS,
    INVERTED,
    TICK_LIMITS,
    joint_name,
    tick_limits_to_rad,
)
from youbotloc.youbot.motors import FAULT_MASK, TICKS_PER_ROUND, ErrorFlags, fault_names

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)

Five = tuple[int, int, int, int, int]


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


def _five(name: str, value: Sequence[Any]) -> None:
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
            _five(name, getattr(self, name))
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

    def __init__(self, config: C, ctx: Any) -> None:
        self.config: C = config
        self.ctx = ctx
        self.clock: Clock = getattr(ctx, "clock", None) or MonotonicClock()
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
        cfg = getattr(self.ctx, "config", None)
        safety = getattr(cfg, "arm_safety", None)
        return 1.2 * (safety.max_speed_rad_s if safety is not None else 0.5)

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


# --------------------------------------------------------------------------------------------
# TMCL (serial, CAN)


@dataclass(frozen=True)
class _TmclJoints:
    #: module address of each joint (default: five single-axis modules 1..5)
    modules: tuple[int, ...] = (1, 2, 3, 4, 5)
    #: motor number of each joint on its module (0..4 for one 5-axis module)
    motors: tuple[int, ...] = (0, 0, 0, 0, 0)
    #: axis parameter with the status/error flags (None: not read, flags stay 0). The reference
    #: does not confirm the number for the youBot's modules: check your module's manual.
    error_flags_param: int | None = field(default=None, metadata={"min": 0, "max": 255})
    #: read the actual velocity too (one more request per joint per read)
    read_velocity: bool = True
    #: check the calibrated flag (GGP bank 2 index 16); false trusts the arm
    check_calibration: bool = True


@dataclass(frozen=True)
class TmclArmJointsConfig(ArmJointsConfig, _TmclJoints):
    """The params of every TMCL arm; the subclass adds its ``transport`` block."""

    def validate(self) -> None:
        ArmJointsConfig.validate(self)
        _five("modules", self.modules)
        _five("motors", self.motors)

    def make_transport(self) -> TmclTransport:
        raise NotImplementedError


@dataclass(frozen=True)
class TmclSerialArmConfig(TmclArmJointsConfig):
    transport: SerialTransportConfig = field(default_factory=SerialTransportConfig)

    def make_transport(self) -> TmclTransport:
        return self.transport.make()


@dataclass(frozen=True)
class TmclCanArmConfig(TmclArmJointsConfig):
    transport: CanTransportConfig = field(default_factory=CanTransportConfig)

    def make_transport(self) -> TmclTransport:
        return self.transport.make()


TC = TypeVar("TC", bound=TmclArmJointsConfig)


class TmclArm(JointArm[TC]):
    """Joints on Trinamic modules spoken to with TMCL; the transport comes from the config.

    A read is GAP 1 (actual position) for the five joints, stamped at the midpoint of those
    round trips, then GAP 3 (actual velocity) and the flags parameter when configured.
    Set-points are MVP ABS in ticks; on open the max positioning velocity (SAP 4) is set to
    the firmware speed cap. Stop sends MVP ABS to the positions just read (hold).
    """

    transport: TmclTransport

    def _joints(self) -> list[tuple[int, int]]:
        return list(zip(self.config.modules, self.config.motors))

    def _open_backend(self) -> None:
        self.transport = self.config.make_transport()
        self.transport.open()
        try:
            speed = self.firmware_speed_rad_s()
            for j, (m, mot) in enumerate(self._joints()):
                self.transport.request(m, Command.GAP, AxisParam.ACTUAL_POSITION, mot)
                self.transport.request(m, Command.SAP, AxisParam.MAX_POSITIONING_VELOCITY, mot,
                                       self.rad_s_to_rpm(j, speed))
        except Exception:
            self.transport.close()
            raise

    def _close_backend(self) -> None:
        self.transport.close()

    def _read_raw(self) -> RawJoints:
        req = self.transport.request
        joints = self._joints()
        t0 = self.clock.now_ns()
        ticks = tuple(req(m, Command.GAP, AxisParam.ACTUAL_POSITION, mot) for m, mot in joints)
        t1 = self.clock.now_ns()
        rpm = (tuple(req(m, Command.GAP, AxisParam.ACTUAL_VELOCITY, mot) for m, mot in joints)
               if self.config.read_velocity else (0,) * 5)
        fp = self.config.error_flags_param
        flags = (tuple(req(m, Command.GAP, fp, mot) & 0xFFFFFFFF for m, mot in joints)
                 if fp is not None else (0,) * 5)
        return RawJoints(ticks, rpm, flags, (t0 + t1) // 2)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        for (m, mot), t in zip(self._joints(), ticks):
            self.transport.request(m, Command.MVP, MvpType.ABS, mot, int(t))

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        if not self.config.check_calibration:
            return (True,) * 5
        cache: dict[int, bool] = {}
        out = []
        for m, _mot in self._joints():
            if m not in cache:
                v = self.transport.request(m, Command.GGP, CALIBRATED_FLAG_INDEX,
                                           USER_VARIABLE_BANK)
                cache[m] = v == 1
            out.append(cache[m])
        return tuple(out)

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        if getattr(self, "transport", None) is not None:
            out.update(self.transport.describe())
        return out


class TmclSerialArm(TmclArm[TmclSerialArmConfig]):
    """``tmcl_serial``: the arm over RS-485/USB (pyserial)."""

    Config = TmclSerialArmConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import serial_link_checks
        return serial_link_checks(kind, spec, cfg)


class TmclCanArm(TmclArm[TmclCanArmConfig]):
    """``tmcl_can``: the arm over CAN (python-can, any interface)."""

    Config = TmclCanArmConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import can_link_checks
        return can_link_checks(kind, spec, cfg)


# --------------------------------------------------------------------------------------------
# EtherCAT


@dataclass(frozen=True)
class EthercatArmConfig(ArmJointsConfig):
    transport: EthercatConfig = field(default_factory=EthercatConfig)
    #: EtherCAT slave positions of joints 1..5 (``youbot-manipulator.cfg``: 5..9)
    slaves: tuple[int, ...] = field(default=(5, 6, 7, 8, 9), metadata={"min": 1})
    #: accepted slave names (substring match); empty accepts any
    slave_names: tuple[str, ...] = ARM_SLAVE_NAMES
    #: ``flag_and_range``: INITIALIZED set and encoder within the tick limits; ``assume``
    calibration_check: Literal["flag_and_range", "assume"] = "flag_and_range"

    def validate(self) -> None:
        ArmJointsConfig.validate(self)
        _five("slaves", self.slaves)


class EthercatArm(JointArm[EthercatArmConfig]):
    """``ethercat``: the arm's five controllers on the youBot's EtherCAT bus.

    Set-points are POSITION_CONTROL values in ticks, refreshed every cycle by the master
    thread; each read takes the images of one cycle, stamped at its receive. The process data
    carries no speed limit: the trajectory from :mod:`youbotloc.arm_pose.motion` is the only
    one, so never send far targets directly.

    The base's wheel controllers (slaves 1-4) are on the same bus, so the arm takes the
    device context's :func:`~youbotloc.drivers.ethercat.shared_master` of its
    ``transport.interface`` (one pysoem master, one cycle thread for both plugins; the first
    plugin to open it sets the transport settings).
    """

    Config = EthercatArmConfig
    capabilities = ("CAP_NET_RAW",)

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import ethercat_link_checks
        return ethercat_link_checks(kind, spec, cfg)

    #: injectable for tests (the fake pysoem master); None imports pysoem
    pysoem_module: ClassVar[Any] = None
    check_permissions: ClassVar[bool] = True
    #: seconds to wait for the first good cycle
    first_cycle_timeout_s: ClassVar[float] = 2.0
    #: encoder ticks beyond the range (and the 0 of the calibration stop) still accepted
    range_slack_ticks: ClassVar[int] = 1000

    def __init__(self, config: EthercatArmConfig, ctx: Any) -> None:
        super().__init__(config, ctx)
        self.master: EthercatMaster | None = None

    @classmethod
    def check_available(cls) -> str | None:
        return pysoem_missing(cls.pysoem_module)

    def _open_backend(self) -> None:
        cfg = self.config

        def hold(master: EthercatMaster) -> None:
            wait_first_cycle(master, self.first_cycle_timeout_s)
            _, images = master.read_inputs(cfg.slaves)
            # hold where the joints are: never let a stale output image move them
            for pos, img in zip(cfg.slaves, images):
                master.write_output(pos, SlaveOutput(img.actual_position,
                                                     ControllerMode.POSITION_CONTROL))

        # one master per interface per device context: the base's wheels are on this bus too
        self.master = open_shared_slaves(self.ctx, cfg.transport, cfg.slaves, cfg.slave_names,
                                         hold, pysoem_module=self.pysoem_module,
                                         check_permissions=self.check_permissions)

    def _close_backend(self) -> None:
        # one user less on the shared master; the bus stops when the base is closed too.
        # While the base keeps it running the joints hold their last set-point.
        master, self.master = self.master, None
        if master is not None:
            master.close()

    def _read_raw(self) -> RawJoints:
        assert self.master is not None
        cfg = self.config
        t, images = self.master.read_inputs(cfg.slaves)
        return RawJoints(tuple(i.actual_position for i in images),
                         tuple(i.actual_velocity for i in images),
                         tuple(i.error_flags for i in images), t)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        assert self.master is not None
        cfg = self.config
        for pos, t in zip(cfg.slaves, ticks):
            self.master.write_output(pos, SlaveOutput(int(t), ControllerMode.POSITION_CONTROL))

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        cfg = self.config
        if cfg.calibration_check == "assume":
            return (True,) * 5
        raw = raw if raw is not None else self._read_raw()
        out = []
        for j, (ticks, flags) in enumerate(zip(raw.ticks, raw.flags)):
            lo_t, hi_t = cfg.tick_limits[j]
            # the calibration stop is encoder 0, just outside the soft range: accept it
            in_range = (min(lo_t, 0) - self.range_slack_ticks <= ticks
                        <= max(hi_t, 0) + self.range_slack_ticks)
            out.append(bool(flags & ErrorFlags.INITIALIZED) and in_range)
        return tuple(out)

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        if self.master is not None:
            out.update(self.master.describe() if hasattr(self.master, "describe") else {})
        return out
