"""The odometry side of the live runtime: base samples at ``fusion.odom_rate_hz`` into the
:class:`~youbotloc.infer.fusion.OdomFusion`, and its estimate out as ``"fused"`` poses.

Odometry stamped on another clock than the runtime's (a base on the youBot PC's clock with no
conversion) is placed at its receipt time, said once. Each fused pose says which fix it rests
on (``fix_source``): the newest fix's path, or ``odometry`` when there is none or it is older
than ``fusion.odometry_only_after_s``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from youbotloc.clock import Clock, Rate, StampGaps, participation, s_to_ns
from youbotloc.config.runtime import FusionConfig
from youbotloc.errors import DeviceError
from youbotloc.infer.fusion import OdomFusion
from youbotloc.infer.observer import RunObserver
from youbotloc.infer.summary import RunState
from youbotloc.interfaces import BaseDriver, PoseSink
from youbotloc.types import Pose2D, PoseEstimate
from youbotloc.writers import event

log = logging.getLogger(__name__)


class OdometryFeed:
    """The odometry thread's work.

    Args:
        base: the base driver (opened by the runtime).
        fusion: the filter.
        clock: the runtime's clock (fused poses are stamped on it).
        cfg: ``runtime.fusion``.
        state: the run's shared counters, lock and stop event.
        sinks: told each ``map -> odom`` correction.
        publish: publishes one pose to every sink.
        withheld: True while the pose guard withholds poses.
        views: told the odometry, the filter's ``map -> odom`` and the base's true pose where
            the base knows it (the simulator).
    """

    def __init__(self, base: BaseDriver, fusion: OdomFusion, clock: Clock, cfg: FusionConfig,
                 state: RunState, sinks: Sequence[PoseSink],
                 publish: Callable[[PoseEstimate], None], withheld: Callable[[], bool],
                 views: RunObserver | None = None) -> None:
        self.views = views
        self.base, self.fusion, self.clock, self.cfg = base, fusion, clock, cfg
        self.state = state
        self.sinks = sinks
        self.publish = publish
        self.withheld = withheld
        self._warned = False
        self.gaps = StampGaps(cfg.odometry_gap_s)

    def time_of(self, t_ns: int, clock_name: str) -> int:
        """A sample's time on the runtime clock: its stamp, or the receipt time when it is
        stamped on another clock."""
        if clock_name == self.clock.name:
            return t_ns
        if not self._warned:
            log.info("odometry stamps are on clock %r: using receipt time on %r", clock_name,
                     self.clock.name)
            self._warned = True
        return self.clock.now_ns()

    def fix_source(self, t_ns: int) -> str:
        """The path of the newest fix a fused pose at ``t_ns`` rests on, or ``odometry``."""
        last = self.fusion.last_fix
        if last is None:
            return "odometry"
        if t_ns - last[0] > s_to_ns(self.cfg.odometry_only_after_s):
            return "odometry"
        return last[1]

    def loop(self) -> None:
        """Read, fuse and publish until the run stops; an error ends the run."""
        stop = self.state.stop_event
        errors_in_row = 0
        try:
            with participation(self.clock):
                rate = Rate(self.clock, self.cfg.odom_rate_hz)
                while not stop.is_set():
                    try:
                        sample = self.base.read()
                    except DeviceError as err:
                        errors_in_row += 1
                        if errors_in_row in (1, 10) or errors_in_row % 100 == 0:
                            log.warning("odometry read failed (%d in a row): %s",
                                        errors_in_row, err,
                                        extra=event("base_error", in_row=errors_in_row))
                        rate.sleep()
                        continue
                    if errors_in_row:
                        log.info("odometry back after %d failed reads", errors_in_row,
                                 extra=event("base_back", failed_reads=errors_in_row))
                        errors_in_row = 0
                    self._gap(sample.odometry.t_ns, sample.odometry.clock)
                    if (self.views is not None and sample.ground_truth is not None
                            and sample.ground_truth_t_ns is not None
                            and sample.ground_truth_clock == self.clock.name):
                        self.views.on_truth(sample.ground_truth_t_ns, sample.ground_truth)
                    self._step(sample.odometry.t_ns, sample.odometry.clock,
                               Pose2D(sample.odometry.x, sample.odometry.y,
                                      sample.odometry.yaw))
                    rate.sleep()
        except BaseException as err:
            self.state.fail(err)

    def _gap(self, t_ns: int, clock_name: str) -> None:
        """Log and count a gap in the odometry (``fusion.odometry_gap_s``, by its own stamps):
        the fusion carries on from the next sample, its uncertainty grown by the distance."""
        gap = self.gaps.step(t_ns)
        if gap is None:
            return
        gap_s = (gap[1] - gap[0]) / 1e9
        log.warning("odometry gap: no base sample for %.3f s (by the %s stamps); fusing on",
                    gap_s, clock_name,
                    extra=event("base_gap", gap_s=round(gap_s, 6), from_t_ns=gap[0],
                                to_t_ns=gap[1], stamps_clock=clock_name))
        with self.state.lock:
            self.state.summary.odometry_gaps += 1
            self.state.summary.odometry_gap_max_s = max(self.state.summary.odometry_gap_max_s,
                                                        gap_s)

    def _step(self, t_ns: int, clock_name: str, odom: Pose2D) -> None:
        t = self.time_of(t_ns, clock_name)
        fused = self.fusion.add_odometry(t, odom)
        if self.views is not None:
            self.views.on_odometry(t, odom, None if fused is None else fused.map_odom)
        if fused is None or self.withheld():
            return
        now = self.clock.now_ns()
        pose = PoseEstimate(t, self.clock.name, fused.pose.x, fused.pose.y, fused.pose.yaw,
                            fused.covariance, max(0, now - t), "fused", -1, self.fix_source(t))
        with self.state.lock:
            self.state.summary.fused += 1
        for s in self.sinks:
            s.publish_map_odom(t, fused.map_odom)
        self.publish(pose)
