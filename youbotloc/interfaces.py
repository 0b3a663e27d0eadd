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
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

from youbotloc.types import BaseSample, Frame, JointState, Pose2D, PoseEstimate

if TYPE_CHECKING:
    import numpy as np

    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check
    from youbotloc.localize.api import GeometricFix, MapGeometry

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
        from youbotloc.youbot.limits import DRIVER_LIMITS_RAD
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


class Camera(Device):
    """A camera whose capture runs on its own thread; consumers take the newest frame."""

    kind = "camera"

    @abc.abstractmethod
    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """The newest frame with ``seq > newer_than``, waiting up to ``timeout_s`` (on the
        driver's clock) for one; ``None`` on timeout. Never returns a frame twice when
        ``newer_than`` is the last ``seq`` seen."""

    @property
    @abc.abstractmethod
    def stats(self) -> CameraStats:
        """Counters so far."""


class PoseSink(Device):
    """Where the runtime publishes poses."""

    kind = "sink"

    #: which pose stream is the sink's main one (``"fused"`` when fusion is on, else
    #: ``"cnn"``); the runtime sets it before :meth:`open`.
    primary_source: str = "cnn"
    #: publish on the caller's thread instead of a background one; the runtime sets it before
    #: :meth:`open` when it replays a recording offline, so no pose is dropped.
    synchronous: bool = False

    @abc.abstractmethod
    def publish(self, pose: PoseEstimate) -> None:
        """Publish one pose. Must not block for long: slow sinks drop, they never queue."""

    def publish_map_odom(self, t_ns: int, map_odom: Pose2D) -> None:
        """The current ``map -> odom`` correction (stamped ``t_ns`` on the host clock), for
        sinks that publish a transform tree. Default: ignored."""


class RunObserver(Protocol):
    """What a run tells an observer beside its sinks (the Foxglove views,
    :mod:`youbotloc.views`), from the run's threads. Every call returns at once: an observer
    queues (newest wins) and does its work on its own thread, except after
    ``open(offline=True)``, where it may work on the caller's thread (nothing is gained by
    dropping when the run waits for nobody). Times are ns on the run's clock.
    """

    def open(self, *, offline: bool, t_base_cam: np.ndarray | None) -> None:
        """The run starts; ``t_base_cam`` is the camera's 4x4 pose in ``base_link``."""
        ...

    def close(self) -> None:
        """The run is over: flush and stop (idempotent)."""
        ...

    def on_map(self, geometry: MapGeometry) -> None:
        """The map the run localizes against (once, before :meth:`open`)."""
        ...

    def on_frame(self, frame: Frame, t_ns: int) -> None:
        """A camera frame the run took (``t_ns``: its capture time)."""
        ...

    def on_pose(self, pose: PoseEstimate) -> None:
        """A pose published to the sinks (``cnn``, ``geometric`` or ``fused``)."""
        ...

    def on_odometry(self, t_ns: int, odom: Pose2D, map_odom: Pose2D | None) -> None:
        """The base's odometry (``odom -> base_link``) and the filter's ``map -> odom``."""
        ...

    def on_truth(self, t_ns: int, pose: Pose2D) -> None:
        """The true base pose where it is known (the simulator)."""
        ...

    def on_fix(self, frame: Frame, t_ns: int, fix: GeometricFix, verdict: str) -> None:
        """One geometric localization of ``frame``; ``verdict``: ``fused``, ``accepted`` or
        the reason it gave no pose (the localizer's, or the run's: ``stale_age``, ``gate``...)."""
        ...

    def on_status(self, t_ns: int, text: str) -> None:
        """The STATUS line."""
        ...
