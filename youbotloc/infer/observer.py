"""What a run tells an observer beside its sinks: the hook the Foxglove views
(:mod:`youbotloc.views`) implement. The runtime is handed one (``Runtime(views=...)``,
``run_live(views=...)``) and never imports the views, so it runs without foxglove-sdk.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import numpy as np

    from youbotloc.localize.api import GeometricFix, MapGeometry
    from youbotloc.types import Frame, Pose2D, PoseEstimate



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

    def on_map(self, geometry: MapGeometry, t_ns: int = 0) -> None:
        """The map the run localizes against, once, at the first frame (``t_ns``: its capture
        time, where a recording puts the scene)."""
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
