"""The interfaces every device plugin implements.

Each plugin class has a ``Config`` dataclass (its ``params``) and is made as
``Plugin(config, ctx)`` by :func:`youbotloc.registry.create`. Devices are context managers:
``open()`` acquires the hardware, ``close()`` releases it and is safe to call twice.

Stamps: every sample carries ``t_ns`` and the name of the clock it was read on. Local devices
stamp on ``ctx.clock`` (the host clock); a remote source (shim, ROS 2, the simulated youBot PC)
stamps on the remote clock, named ``"remote"``, and the timesync model converts.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from youbotloc.types import BaseSample, Frame, JointState, Pose2D, PoseEstimate
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

_D = TypeVar("_D", bound="Device")


class Device(abc.ABC):  # noqa: B024 - hooks are optional, kinds add abstract methods
    """Open/close and context management shared by all plugins."""

    kind: ClassVar[str] = ""
    Config: ClassVar[type | None] = None
    #: Linux capabilities a service running this plugin needs beyond its user's groups
    #: (``"CAP_NET_RAW"`` for raw EtherCAT frames); ``deploy/install.sh`` adds a drop-in and
    #: ``youbotloc doctor`` checks it is there.
    capabilities: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def check_available(cls) -> str | None:
        """``None`` if the plugin can run here, else why not (missing SDK and the extra)."""
        return None

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        """This plugin's own ``youbotloc doctor`` checks for the section ``kind`` (``base``,
        ``arm``, ``camera`` or ``sinks[i]``) configured as ``spec`` in ``cfg``.

        Called on the class, before anything is opened: a check may look at ports, files and
        permissions and may ask a device for a harmless reply, but never moves a motor. Each
        :class:`~youbotloc.doctor.Check` says what is wrong and how to fix it. Default: none.
        """
        return []

    def open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device. Default: nothing to do."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device; idempotent."""

    def __enter__(self: _D) -> _D:
        self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        """Facts for session metadata and ``doctor`` (mode, firmware, port...)."""
        return {"plugin": type(self).__name__}


class BaseDriver(Device):
    """The omnidirectional base: wheel encoders, odometry, optional velocity commands."""

    kind = "base"

    @abc.abstractmethod
    def read(self) -> BaseSample:
        """Read the encoders once, stamp the read, update and return odometry."""

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        """Command a body twist (m/s, m/s, rad/s). Must be repeated before the command timeout."""
        raise NotImplementedError(f"{type(self).__name__} does not take velocity commands")

    def velocity_limits(self) -> tuple[float, float] | None:
        """``(max linear m/s, max angular rad/s)`` that :meth:`set_velocity` accepts, so a
        drive plan can be refused before it starts; ``None`` (the default) when the base does
        not say."""
        return None

    def read_rate_hz(self) -> float | None:
        """The rate (Hz) the base is meant to be read at (the hardware drivers' and the sim's
        ``rate_hz``), for a caller that serves its reads on; ``None`` (the default): no
        preference."""
        return None

    def stop(self) -> None:
        """Stop the wheels now."""


class ArmDriver(Device):
    """The 5-axis arm. Angles are driver/URDF joint positions in radians."""

    kind = "arm"
    joint_count: ClassVar[int] = 5

    @abc.abstractmethod
    def read(self) -> JointState:
        """Read the joint angles once, stamped."""

    @abc.abstractmethod
    def command_positions(self, q: Sequence[float]) -> None:
        """Send one position set-point for every joint (radians). No limit checks here:
        callers go through :mod:`youbotloc.arm_pose` which refuses unsafe targets first."""

    def limits(self) -> Sequence[tuple[float, float]]:
        """Joint limits (rad) this arm enforces; default the reference's driver limits."""
        return DRIVER_LIMITS_RAD

    def is_calibrated(self) -> bool:
        return self.read().calibrated

    def stop(self) -> None:
        """Hold the current position / stop moving."""


@dataclass
class CameraStats:
    """Counts since open: frames delivered, repeated, dropped by the device, reconnects."""

    new: int = 0
    duplicate: int = 0
    dropped: int = 0
    reconnects: int = 0
    last_age_ns: int = 0


@dataclass(frozen=True)
class CameraEvent:
    """Something the recorder should log (``events.jsonl``): a loss, a reconnect, the end.

    ``kind`` is ``"disconnected"``, ``"reconnect_failed"``, ``"reconnected"``,
    ``"stamp_fallback"`` or ``"end"``. ``gap_ns`` (on ``reconnect_failed`` and ``reconnected``)
    is the outage so far, from the last frame before the loss; the exact gap between frames is
    on the next frame's ``meta["gap_before_ns"]``.
    """

    t_ns: int
    clock: str
    kind: str
    detail: str = ""
    gap_ns: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def as_event(self) -> tuple[str, str, dict[str, Any]]:
        """``(kind, message, extra)`` of its ``events.jsonl`` line, the recorder's and the
        runtime's alike: ``camera_<kind>``, with the camera's own stamp and the gap so far."""
        extra: dict[str, Any] = {"camera_t_ns": self.t_ns, "camera_clock": self.clock}
        if self.gap_ns is not None:
            extra["gap_s"] = self.gap_ns / 1e9
        return f"camera_{self.kind}", self.detail or self.kind, extra

    @property
    def is_loss(self) -> bool:
        """A disconnect or a failed reconnect: worth a warning."""
        return self.kind in ("disconnected", "reconnect_failed")


class Camera(Device):
    """A camera whose capture runs on its own thread; consumers take the newest frame.

    Besides frames and counters, callers (the recorder, the runtime) may ask every camera for
    its events (:meth:`pop_events`) and whether its stream has ended (:attr:`finished`). The
    defaults here are those of a live camera that reports nothing: no events, never finished.
    A camera that reports its own losses and reconnects sets :attr:`reports_events`; one that
    is a finite source (a replay) says when it is done through :attr:`finished`.
    """

    kind = "camera"
    #: :meth:`pop_events` reports the camera's losses (``disconnected``) and the first frame
    #: after a reconnect carries ``meta["gap_before_ns"]``: the recorder takes its gap records
    #: from the camera. False: the recorder's own fallback (:mod:`youbotloc.record.gaps`).
    reports_events: ClassVar[bool] = False
    #: the device is a V4L2 video node (``/dev/videoN``), which ``doctor`` checks for access.
    uses_v4l2_device: ClassVar[bool] = False

    @abc.abstractmethod
    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """The newest frame with ``seq > newer_than``, waiting up to ``timeout_s`` (on the
        driver's clock) for one; ``None`` on timeout. Never returns a frame twice when
        ``newer_than`` is the last ``seq`` seen."""

    def next_frame(self, timeout_s: float = 1.0, *, after: int = -1) -> Frame | None:
        """The oldest frame with ``seq > after`` that the camera still holds (the last
        :meth:`hold` frames), waiting up to ``timeout_s`` for one; ``None`` on timeout. A
        consumer that wants every frame (the recorder) takes them in order with it and rides
        out a late wake-up. Default: a camera that holds only its newest frame (:meth:`latest`).
        """
        return self.latest(timeout_s, newer_than=after)

    def hold(self, frames: int) -> None:
        """Keep the last ``frames`` frames (at least 1, the newest) for :meth:`next_frame`,
        from now on. Default: a camera that cannot hold more, ignored."""

    @property
    @abc.abstractmethod
    def stats(self) -> CameraStats:
        """Counters so far."""

    @property
    def finished(self) -> bool:
        """True once a finite source delivered its last frame and that frame was taken.
        Default: a live camera, never finished."""
        return False

    def pop_events(self) -> list[CameraEvent]:
        """Events since the last call (disconnects, reconnects, stamp fallbacks, end).
        Default: a camera that reports none."""
        return []

    @property
    def waits_for_consumer(self) -> bool:
        """True when the camera holds each frame until it was taken instead of keeping to
        real time (a replay with ``realtime: false``): a consumer loses nothing by being slow,
        so it need not drop. Default: a live camera, false."""
        return False


class PoseSink(Device):
    """Where the runtime publishes poses."""

    kind = "sink"

    #: which pose stream is the sink's main one (``"fused"`` when fusion is on, else
    #: ``"cnn"``); the runtime sets it before :meth:`open`.
    primary_source: str = "cnn"
    #: publish on the caller's thread instead of a background one; the runtime sets it before
    #: :meth:`open` when it replays a recording offline, so no pose is dropped.
    synchronous: bool = False
    #: poses this sink dropped because it was busy (the run summary adds them up); a sink that
    #: never drops keeps 0.
    dropped: int = 0

    @abc.abstractmethod
    def publish(self, pose: PoseEstimate) -> None:
        """Publish one pose. Must not block for long: slow sinks drop, they never queue."""

    def publish_map_odom(self, t_ns: int, map_odom: Pose2D) -> None:
        """The current ``map -> odom`` correction (stamped ``t_ns`` on the host clock), for
        sinks that publish a transform tree. Default: ignored."""
