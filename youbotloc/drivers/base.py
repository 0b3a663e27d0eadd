"""youBot base drivers on real motor controllers: TMCL over serial or CAN, and EtherCAT.

:class:`WheelBase` does the shared work once: stamping each read on the host clock, int32
encoder wrap-around, ticks to wheel angles (gear ratio and ticks per round from
``geometry``), mecanum forward kinematics, odometry integration in youbot_driver's order
(:mod:`youbotloc.youbot.mecanum`), the optional velocity commands with a command timeout that
stops the wheels, and the motor error flags (logged when they appear, carried in every
sample, optionally fatal; names from :mod:`youbotloc.youbot.motors`). A backend implements
four hooks, like python-can's ``_recv_internal``: ``_open_backend``, ``_close_backend``,
``_read_raw`` (one read of the four wheels: raw int32 ticks, motor rpm, flags) and
``_send_rpm`` (the four motor rpm set-points). The simulated base
(:class:`youbotloc.sim.base.SimBase`) is one more backend of the same class.

``WheelBase`` is generic over its config (``WheelBase[TmclSerialBaseConfig]``): anything with
the fields of :class:`WheelParams`.

Plugins (``base: {plugin: NAME, params: ...}``):

* ``tmcl_serial`` (:class:`TmclSerialBase`): ``transport: {port, baudrate, ...}``,
  ``modules`` / ``motors`` per wheel (LF, RF, LB, RB);
* ``tmcl_can`` (:class:`TmclCanBase`): ``transport: {interface, channel, host_id, ...}``;
* ``ethercat`` (:class:`EthercatBase`): ``transport: {interface, cycle_hz, ...}``,
  ``slaves`` (positions, default 1..4) and the accepted slave names.

``read()`` reads once; ``samples()`` yields reads at ``rate_hz`` on the context clock. The
command timeout is checked by a watchdog thread (real clocks) and before every read, on the
host monotonic clock whatever clock the samples are stamped on (a virtual clock in tests).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Protocol, TypeVar

from youbotloc.clock import Clock, Rate, interval_clock, s_to_ns
from youbotloc.drivers.ethercat import (
    BASE_SLAVE_NAMES,
    ControllerMode,
    EthercatConfig,
    EthercatMaster,
    SlaveOutput,
    open_shared_slaves,
    pysoem_missing,
    wait_first_cycle,
)
from youbotloc.drivers.tmcl import AxisParam, Command
from youbotloc.drivers.transport import (
    CanTransportConfig,
    SerialTransportConfig,
    TmclTransport,
)
from youbotloc.errors import DeviceStatusError, SafetyError
from youbotloc.interfaces import BaseDriver
from youbotloc.types import BaseSample, Odometry, Pose2D, WheelState
from youbotloc.youbot import mecanum
from youbotloc.youbot.mecanum import BaseGeometry, OdometryIntegrator
from youbotloc.youbot.motors import FAULT_MASK, fault_names, unwrap_int32

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)

Quad = tuple[int, int, int, int]
QuadF = tuple[float, float, float, float]


def quad(values: Any) -> Quad:
    """Four ints (LF, RF, LB, RB) from any sequence of four numbers."""
    a, b, c, d = (int(v) for v in values)
    return a, b, c, d


@dataclass(frozen=True)
class RawWheels:
    """One backend read: int32 encoder ticks, motor rpm and error flags, LF RF LB RB.

    ``t_ns`` is the time of the position read if the backend knows it better than the
    midpoint of the ``_read_raw`` call (EtherCAT: the cycle's receive), on the host clock or
    on ``clock`` when the backend stamps its reads on another one (the sim: the youBot PC's).
    ``ground_truth`` is a true pose beside the encoders (the sim only), stamped
    ``ground_truth_t_ns`` on ``ground_truth_clock``.
    """

    ticks: Quad
    rpm: Quad
    flags: Quad = (0, 0, 0, 0)
    t_ns: int | None = None
    clock: str | None = None
    ground_truth: Pose2D | None = None
    ground_truth_t_ns: int | None = None
    ground_truth_clock: str | None = None


class WheelParams(Protocol):
    """The params :class:`WheelBase` reads (:class:`WheelBaseConfig` has them all)."""

    @property
    def geometry(self) -> BaseGeometry: ...
    @property
    def rate_hz(self) -> float: ...
    @property
    def command_timeout_s(self) -> float: ...
    @property
    def max_linear_m_s(self) -> float: ...
    @property
    def max_angular_rad_s(self) -> float: ...
    @property
    def fail_on_fault(self) -> bool: ...
    @property
    def stop_on_fault(self) -> bool: ...


C = TypeVar("C", bound=WheelParams)


@dataclass(frozen=True)
class WheelBaseConfig:
    """Params every wheel base shares (the geometry block defaults to ``youbot-base.cfg``)."""

    geometry: BaseGeometry = field(default_factory=BaseGeometry)
    rate_hz: float = field(default=100.0, metadata={"min": 1.0, "max": 2000.0})
    #: a velocity command older than this stops the wheels
    command_timeout_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    max_linear_m_s: float = field(default=0.8, metadata={"gt": 0.0, "max": 5.0})
    max_angular_rad_s: float = field(default=1.5, metadata={"gt": 0.0, "max": 20.0})
    #: raise DeviceStatusError from read() when a fault flag (over-current, ...) is set
    fail_on_fault: bool = False
    #: stop commanded wheels when a fault flag appears
    stop_on_fault: bool = True


@dataclass
class BaseStats:
    reads: int = 0
    command_timeouts: int = 0
    faults_seen: int = 0
    wraps: int = 0


class WheelBase(BaseDriver, Generic[C]):
    """Shared work of every wheel-encoder base driver (see the module docstring)."""

    Config: ClassVar[type[Any]] = WheelBaseConfig

    def __init__(self, config: C, ctx: Any) -> None:
        self.config: C = config
        self.ctx = ctx
        self.clock: Clock = ctx.clock
        # command ages are measured on a monotonic clock: an NTP step of a realtime context
        # clock (the shim's) must not hold a stale command alive past command_timeout_s
        self._timer: Clock = interval_clock(self.clock)
        self.geo = config.geometry
        self.stats = BaseStats()
        self._odo = OdometryIntegrator(self.geo)
        self._unwrapped: list[int] | None = None
        self._last_ticks: Quad | None = None
        self._last_flags: Quad = (0, 0, 0, 0)
        self._is_open = False
        self._io_lock = threading.RLock()
        self._cmd_t_ns: int | None = None  # _timer time of the last command, None = stopped
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()

    # -- hooks ------------------------------------------------------------------------------

    def _open_backend(self) -> None:
        raise NotImplementedError

    def _close_backend(self) -> None:
        raise NotImplementedError

    def _read_raw(self) -> RawWheels:
        raise NotImplementedError

    def _send_rpm(self, rpm: Quad) -> None:
        raise NotImplementedError

    def _stop_backend(self) -> None:
        self._send_rpm((0, 0, 0, 0))

    # -- lifecycle --------------------------------------------------------------------------

    def open(self) -> None:
        if self._is_open:
            return
        self._open_backend()
        self._is_open = True
        self._odo.reset()
        self._unwrapped = None
        if not self.clock.is_virtual:
            self._watchdog_stop.clear()
            self._watchdog = threading.Thread(target=self._watch, name="base-cmd-watchdog",
                                              daemon=True)
            self._watchdog.start()

    def close(self) -> None:
        if not self._is_open:
            return
        self._watchdog_stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
            self._watchdog = None
        try:
            if self._cmd_t_ns is not None:
                self.stop()
        except Exception as err:
            log.warning("stopping the wheels on close failed: %s", err)
        finally:
            self._is_open = False
            self._close_backend()

    def reset_odometry(self, pose: Pose2D | None = None) -> None:
        """Restart integration at ``pose`` (default the origin) from the next read (the wheel
        angles go on counting)."""
        with self._io_lock:
            self._odo.reset(pose)

    # -- reading ----------------------------------------------------------------------------

    def read(self) -> BaseSample:
        """Read the four wheels once, stamp the read, update and return odometry."""
        with self._io_lock:
            self._check_command_timeout()
            t0 = self.clock.now_ns()
            raw = self._read_raw()
            t1 = self.clock.now_ns()
            t = raw.t_ns if raw.t_ns is not None else (t0 + t1) // 2
            return self._process(raw, t)

    def samples(self, count: int | None = None, rate_hz: float | None = None
                ) -> Iterator[BaseSample]:
        """Yield reads at ``rate_hz`` (default ``config.rate_hz``) on the context clock."""
        rate = Rate(self.clock, rate_hz or self.config.rate_hz)
        n = 0
        while count is None or n < count:
            yield self.read()
            n += 1
            rate.sleep()

    def _process(self, raw: RawWheels, t_ns: int) -> BaseSample:
        ticks = quad(raw.ticks)
        if self._unwrapped is None or self._last_ticks is None:
            # wheel angles count from the first read after open: the counters may come up
            # anywhere in int32 (1e5 rad of wheel), odometry needs only the steps
            self._unwrapped = [0, 0, 0, 0]
        else:
            for i in range(4):
                step = unwrap_int32(self._last_ticks[i], ticks[i])
                if (self._last_ticks[i] + step) != ticks[i]:
                    self.stats.wraps += 1
                self._unwrapped[i] += step
        self._last_ticks = ticks
        geo, unwrapped = self.geo, self._unwrapped
        angles: QuadF = (geo.ticks_to_rad(unwrapped[0], 0), geo.ticks_to_rad(unwrapped[1], 1),
                         geo.ticks_to_rad(unwrapped[2], 2), geo.ticks_to_rad(unwrapped[3], 3))
        rpm = raw.rpm
        vel: QuadF = (geo.rpm_to_rad_s(rpm[0], 0), geo.rpm_to_rad_s(rpm[1], 1),
                      geo.rpm_to_rad_s(rpm[2], 2), geo.rpm_to_rad_s(rpm[3], 3))
        pose = self._odo.update(angles)
        vx, vy, wz = mecanum.forward(vel, geo)
        self.stats.reads += 1
        flags = quad(raw.flags)
        self._check_flags(flags)
        name = raw.clock or self.clock.name
        wheels = WheelState(t_ns, name, ticks, angles, vel, flags)
        odo = Odometry(t_ns, name, pose.x, pose.y, pose.yaw, vx, vy, wz)
        return BaseSample(wheels, odo, raw.ground_truth, raw.ground_truth_t_ns,
                          raw.ground_truth_clock)

    def _check_flags(self, flags: Quad) -> None:
        if flags == self._last_flags and not any(f & FAULT_MASK for f in flags):
            return  # the common case, kept cheap
        faults = [(i, fault_names(f)) for i, f in enumerate(flags) if fault_names(f)]
        if tuple(flags) != self._last_flags:
            for i, names in faults:
                if fault_names(self._last_flags[i]) != names:
                    self.stats.faults_seen += 1
                    log.warning("base wheel %s: motor controller fault %s",
                                _WHEELS[i], "|".join(names))
            self._last_flags = flags
            if faults and self.config.stop_on_fault and self._cmd_t_ns is not None:
                log.warning("stopping the base after a motor fault")
                self.stop()
        if faults and self.config.fail_on_fault:
            text = "; ".join(f"{_WHEELS[i]}: {'|'.join(n)}" for i, n in faults)
            raise DeviceStatusError(f"base motor controller fault: {text}")

    @property
    def faults(self) -> dict[str, list[str]]:
        """Fault flag names per wheel from the last read (empty lists when all is well)."""
        return {w: fault_names(f) for w, f in zip(_WHEELS, self._last_flags)}

    # -- commands ---------------------------------------------------------------------------

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        """Command a body twist (m/s, m/s, rad/s); repeat within ``command_timeout_s``.

        Raises:
            SafetyError: the twist exceeds ``max_linear_m_s`` / ``max_angular_rad_s`` or is
                not finite (nothing is sent).
        """
        if not all(math.isfinite(v) for v in (vx, vy, wz)):
            raise SafetyError(f"base velocity must be finite, got ({vx}, {vy}, {wz})")
        if math.hypot(vx, vy) > self.config.max_linear_m_s:
            raise SafetyError(f"base speed {math.hypot(vx, vy):.3f} m/s exceeds max_linear_m_s"
                              f" = {self.config.max_linear_m_s}")
        if abs(wz) > self.config.max_angular_rad_s:
            raise SafetyError(f"base turn rate {abs(wz):.3f} rad/s exceeds max_angular_rad_s "
                              f"= {self.config.max_angular_rad_s}")
        w = mecanum.inverse(vx, vy, wz, self.geo)
        rpm = quad(round(self.geo.rad_s_to_rpm(w[i], i)) for i in range(4))
        with self._io_lock:
            self._send_rpm(rpm)
            self._cmd_t_ns = self._timer.now_ns() if any(rpm) else None

    def stop(self) -> None:
        """Stop the wheels now."""
        with self._io_lock:
            self._stop_backend()
            self._cmd_t_ns = None

    def _check_command_timeout(self) -> None:
        t = self._cmd_t_ns
        if t is None:
            return
        if self._timer.now_ns() - t > s_to_ns(self.config.command_timeout_s):
            self.stats.command_timeouts += 1
            log.warning("no base velocity command for %.2f s: stopping the wheels",
                        self.config.command_timeout_s)
            self.stop()

    def _watch(self) -> None:
        period = min(0.05, self.config.command_timeout_s / 4)
        while not self._watchdog_stop.wait(period):
            if self._cmd_t_ns is None:
                continue
            try:
                with self._io_lock:
                    self._check_command_timeout()
            except Exception as err:
                log.error("base watchdog could not stop the wheels: %s", err)

    def describe(self) -> dict[str, Any]:
        return {"plugin": type(self).__name__, "rate_hz": self.config.rate_hz,
                "geometry": dataclasses.asdict(self.geo), "stats": dataclasses.asdict(self.stats)}


_WHEELS = ("LF", "RF", "LB", "RB")


# --------------------------------------------------------------------------------------------
# TMCL


@dataclass(frozen=True)
class _TmclWheels:
    #: module address of each wheel, LF RF LB RB (one single-axis module per wheel)
    modules: tuple[int, int, int, int] = (1, 2, 3, 4)
    #: motor number of each wheel on its module (0..3 for one 4-axis module)
    motors: tuple[int, int, int, int] = (0, 0, 0, 0)
    #: axis parameter holding the status/error flags (None: not read, flags stay 0)
    error_flags_param: int | None = field(default=None, metadata={"min": 0, "max": 255})


class _MakesTmclTransport(Protocol):
    def make(self) -> TmclTransport: ...


class TmclWheelParams(WheelParams, Protocol):
    """The params of a TMCL base: :class:`WheelParams`, the wheels' modules and a transport."""

    @property
    def modules(self) -> Quad: ...
    @property
    def motors(self) -> Quad: ...
    @property
    def error_flags_param(self) -> int | None: ...
    @property
    def transport(self) -> _MakesTmclTransport: ...


TC = TypeVar("TC", bound=TmclWheelParams)


class TmclBase(WheelBase[TC]):
    """Wheels on Trinamic modules spoken to with TMCL; the transport comes from the config.

    A read is GAP 1 (actual position) for the four wheels, stamped at the midpoint of those
    four round trips, then GAP 3 (actual velocity) and, if configured, the flags parameter.
    Velocity commands are ROR (ROL when negative) with the motor rpm; stop is MST.
    """

    transport: TmclTransport

    def _open_backend(self) -> None:
        self.transport = self.config.transport.make()
        self.transport.open()
        try:
            for m, mot in self._wheels():
                self.transport.request(m, Command.GAP, AxisParam.ACTUAL_POSITION, mot)
        except Exception:
            self.transport.close()
            raise

    def _close_backend(self) -> None:
        self.transport.close()

    def _wheels(self) -> list[tuple[int, int]]:
        return list(zip(self.config.modules, self.config.motors))

    def _read_raw(self) -> RawWheels:
        req = self.transport.request
        wheels = self._wheels()
        t0 = self.clock.now_ns()
        ticks = tuple(req(m, Command.GAP, AxisParam.ACTUAL_POSITION, mot) for m, mot in wheels)
        t1 = self.clock.now_ns()
        rpm = tuple(req(m, Command.GAP, AxisParam.ACTUAL_VELOCITY, mot) for m, mot in wheels)
        fp = self.config.error_flags_param
        flags = (quad(req(m, Command.GAP, fp, mot) & 0xFFFFFFFF for m, mot in wheels)
                 if fp is not None else (0, 0, 0, 0))
        return RawWheels(quad(ticks), quad(rpm), flags, (t0 + t1) // 2)

    def _send_rpm(self, rpm: Quad) -> None:
        # ROR with the speed, ROL for negative speeds: firmwares differ on signed ROR values
        for (m, mot), v in zip(self._wheels(), rpm):
            cmd = Command.ROR if v >= 0 else Command.ROL
            self.transport.request(m, cmd, 0, mot, abs(int(v)))

    def _stop_backend(self) -> None:
        for m, mot in self._wheels():
            self.transport.request(m, Command.MST, 0, mot, 0)

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        out.update(self.transport.describe() if getattr(self, "transport", None) else {})
        return out


@dataclass(frozen=True)
class TmclSerialBaseConfig(WheelBaseConfig, _TmclWheels):
    transport: SerialTransportConfig = field(default_factory=SerialTransportConfig)


@dataclass(frozen=True)
class TmclCanBaseConfig(WheelBaseConfig, _TmclWheels):
    transport: CanTransportConfig = field(default_factory=CanTransportConfig)


class TmclSerialBase(TmclBase[TmclSerialBaseConfig]):
    """``tmcl_serial``: the base over RS-485/USB (pyserial)."""

    Config = TmclSerialBaseConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import serial_link_checks
        return serial_link_checks(kind, spec, cfg)


class TmclCanBase(TmclBase[TmclCanBaseConfig]):
    """``tmcl_can``: the base over CAN (python-can, any interface)."""

    Config = TmclCanBaseConfig

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import can_link_checks
        return can_link_checks(kind, spec, cfg)


# --------------------------------------------------------------------------------------------
# EtherCAT


@dataclass(frozen=True)
class EthercatBaseConfig(WheelBaseConfig):
    transport: EthercatConfig = field(default_factory=EthercatConfig)
    #: EtherCAT slave positions of LF, RF, LB, RB (``youbot-base.cfg`` JointTopology)
    slaves: tuple[int, int, int, int] = field(default=(1, 2, 3, 4), metadata={"min": 1})
    #: accepted slave names (substring match); empty accepts any
    slave_names: tuple[str, ...] = BASE_SLAVE_NAMES


class EthercatBase(WheelBase[EthercatBaseConfig]):
    """``ethercat``: the base's four controllers on the youBot's EtherCAT bus.

    Velocity commands are VELOCITY_CONTROL set-points in motor rpm, refreshed every cycle by
    the master thread; stop is a zero-velocity set-point. Each read takes the images of one
    cycle, stamped at that cycle's receive.
    """

    Config = EthercatBaseConfig
    capabilities = ("CAP_NET_RAW",)

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        from youbotloc.drivers.doctor import ethercat_link_checks
        return ethercat_link_checks(kind, spec, cfg)

    #: injectable for tests (the fake pysoem master); None imports pysoem
    pysoem_module: ClassVar[Any] = None
    check_permissions: ClassVar[bool] = True

    def __init__(self, config: EthercatBaseConfig, ctx: Any) -> None:
        super().__init__(config, ctx)
        self.master: EthercatMaster | None = None

    @classmethod
    def check_available(cls) -> str | None:
        return pysoem_missing(cls.pysoem_module)

    def _open_backend(self) -> None:
        cfg = self.config

        def stand_still(master: EthercatMaster) -> None:
            for pos in cfg.slaves:
                master.write_output(pos, SlaveOutput(0, ControllerMode.VELOCITY_CONTROL))
            wait_first_cycle(master, 2)
            master.read_inputs(cfg.slaves)

        self.master = open_shared_slaves(self.ctx, cfg.transport, cfg.slaves, cfg.slave_names,
                                         stand_still, pysoem_module=self.pysoem_module,
                                         check_permissions=self.check_permissions)

    def _close_backend(self) -> None:
        master, self.master = self.master, None
        if master is None:
            return
        try:  # leave the wheels at zero velocity: send it for a few cycles before closing
            cfg = self.config
            for pos in cfg.slaves:
                master.write_output(pos, SlaveOutput(0, ControllerMode.VELOCITY_CONTROL))
            for _ in range(3):
                master.wait_cycle(0.1)
        except Exception as err:
            log.warning("could not send the final stop over EtherCAT: %s", err)
        finally:
            master.close()

    def _read_raw(self) -> RawWheels:
        assert self.master is not None
        t, images = self.master.read_inputs(self.config.slaves)
        return RawWheels(quad(i.actual_position for i in images),
                         quad(i.actual_velocity for i in images),
                         quad(i.error_flags for i in images), t)

    def _send_rpm(self, rpm: Quad) -> None:
        assert self.master is not None
        for pos, v in zip(self.config.slaves, rpm):
            self.master.write_output(pos, SlaveOutput(int(v), ControllerMode.VELOCITY_CONTROL))

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        if self.master is not None:
            out.update(self.master.describe())
        return out
