"""The wheel-base framework: what every youBot base driver does once, whatever the bus.

:class:`WheelBase` does the shared work: stamping each read on the host clock, int32
encoder wrap-around, ticks to wheel angles (gear ratio and ticks per round from
``geometry``), mecanum forward kinematics, odometry integration in youbot_driver's order
(:mod:`youbotloc.youbot.mecanum`), the optional velocity commands with a command timeout that
stops the wheels, and the motor error flags (logged when they appear, carried in every
sample, optionally fatal; names from :mod:`youbotloc.youbot.motors`). A backend implements
four hooks, like python-can's ``_recv_internal``: ``_open_backend``, ``_close_backend``,
``_read_raw`` (one read of the four wheels: raw int32 ticks, motor rpm, flags) and
``_send_rpm`` (the four motor rpm set-points).

The backends are their own modules, each holding an axis group of :mod:`youbotloc.drivers.axes`
for its bus: :mod:`youbotloc.drivers.tmcl_base` (``tmcl_serial``, ``tmcl_can``) and
:mod:`youbotloc.drivers.ethercat_base` (``ethercat``). The simulated base
(:class:`youbotloc.sim.base.SimBase`) is one more backend of the same class.

``WheelBase`` is generic over its config (``WheelBase[TmclSerialBaseConfig]``): anything with
the fields of :class:`WheelParams`.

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
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from youbotloc.clock import Clock, Rate, interval_clock, s_to_ns
from youbotloc.errors import DeviceStatusError, SafetyError
from youbotloc.interfaces import BaseDriver
from youbotloc.registry import DeviceContext
from youbotloc.types import BaseSample, Odometry, Pose2D, WheelState
from youbotloc.youbot import mecanum
from youbotloc.youbot.mecanum import BaseGeometry, OdometryIntegrator
from youbotloc.youbot.motors import FAULT_MASK, fault_names, unwrap_int32

log = logging.getLogger(__name__)

Quad = tuple[int, int, int, int]
QuadF = tuple[float, float, float, float]
_WHEELS = ("LF", "RF", "LB", "RB")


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

    def __init__(self, config: C, ctx: DeviceContext) -> None:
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

    def read_rate_hz(self) -> float:
        """The config's ``rate_hz`` (also :meth:`samples`' default)."""
        return float(self.config.rate_hz)

    def velocity_limits(self) -> tuple[float, float]:
        """The config's ``max_linear_m_s`` and ``max_angular_rad_s``, which
        :meth:`set_velocity` enforces."""
        return float(self.config.max_linear_m_s), float(self.config.max_angular_rad_s)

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
