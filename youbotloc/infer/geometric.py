"""The geometric-localizer thread of the live runtime.

With a map localizer (``runtime.localizer``, a :class:`~youbotloc.localize.api.Localizer`),
this thread localizes the newest frame against the map at whatever rate the CPU allows (frames
it could not take are dropped, never queued), with the fused estimate at that frame's capture
time as its prior. Accepted fixes go into the same filter with their own covariance, stamped
at the capture time; rejected and stale ones are counted by reason.

Under a virtual clock the thread takes part in virtual time and charges its wall-clock compute
time to the clock (it sleeps until the frame's take time plus ``GeometricFix.compute_ms``), so
its fixes arrive as late and as seldom as they would live.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from youbotloc.clock import Clock, participation, s_to_ns
from youbotloc.config.runtime import RuntimeConfig
from youbotloc.geometry import compose
from youbotloc.infer.fusion import OdomFusion, covariance_problem, pose_problem
from youbotloc.infer.pipeline import MAX_PLAUSIBLE_AGE_NS, Mailbox, latency_start
from youbotloc.infer.summary import RunState
from youbotloc.localize.api import GeometricFix
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.writers import event
from youbotloc.youbot.kinematics import camera_to_base_2d

if TYPE_CHECKING:
    from youbotloc.infer.observer import RunObserver
    from youbotloc.localize.api import GeometricFix, Localizer

log = logging.getLogger(__name__)


class GeometricThread:
    """Newest frames in, geometric fixes out (into the fusion, and published raw without it
    or with ``publish_raw``).

    Args:
        localizer: the map localizer.
        clock: the runtime's clock.
        rc: the ``runtime`` section.
        fusion: the filter (``None``: fixes are published raw, with no prior).
        state: the run's shared counters, lock and stop event.
        geo_offset: the camera's planar pose in the base frame for a camera-frame map.
        publish: publishes one pose to every sink.
        withheld: True while the pose guard withholds poses.
        grab_timeout_s: how long one wait for a frame lasts (real time).
        views: told every localization and its verdict.
    """

    #: how often the localizer looks for a new frame under a virtual clock
    poll_ns = 5_000_000

    def __init__(self, localizer: Localizer, clock: Clock, rc: RuntimeConfig,
                 fusion: OdomFusion | None, state: RunState, geo_offset: Pose2D | None,
                 publish: Callable[[PoseEstimate], None], withheld: Callable[[], bool],
                 grab_timeout_s: float, views: RunObserver | None = None) -> None:
        self.views = views
        self.localizer, self.clock, self.rc, self.fusion = localizer, clock, rc, fusion
        self.state = state
        self.geo_offset = geo_offset
        self.publish = publish
        self.withheld = withheld
        self.grab_timeout_s = grab_timeout_s
        self.max_plausible_age_ns = MAX_PLAUSIBLE_AGE_NS
        self.box = Mailbox()
        #: geometric fixes that gave no pose, by reason (under ``state.lock``)
        self.counts: Counter[str] = Counter()

    def offer(self, frame: Frame, t_cap: int, t_recv: int) -> None:
        """Hand the newest frame to the thread; one it never took is dropped (counted)."""
        if self.box.put((frame, t_cap, t_recv)) is not None:
            with self.state.lock:
                self.state.summary.geometric_skipped += 1

    def progress(self) -> tuple[int, int, dict[str, int]]:
        """(attempts, fused, rejected by reason) so far, for the STATUS line."""
        s = self.state.summary
        with self.state.lock:
            return s.geometric_attempts, s.geometric_fused, dict(self.counts)

    def _take(self) -> tuple[Frame, int, int] | None:
        if not self.clock.is_virtual:
            item = self.box.get(self.grab_timeout_s)
            return item if item is not None else None
        # virtual time: wait by sleeping on the clock, so time moves while nothing is to do
        stop = self.state.stop_event
        while not stop.is_set() and not self.box.closed:
            item = self.box.get(0.0)
            if item is not None:
                return item  # type: ignore[no-any-return]
            self.clock.sleep_ns(self.poll_ns)
        return None

    def loop(self) -> None:
        """Localize until the run stops; an error (not one frame's) ends the run."""
        lc = self.rc.localizer
        min_period = s_to_ns(1.0 / lc.max_rate_hz) if lc.max_rate_hz > 0 else 0
        last_start: int | None = None
        stop = self.state.stop_event
        try:
            with participation(self.clock):
                while not stop.is_set():
                    if min_period and last_start is not None:
                        self.clock.sleep_until_ns(last_start + min_period)
                    item = self._take()
                    if item is None:
                        continue
                    frame, t_cap, t_recv = item
                    t_take = last_start = self.clock.now_ns()
                    prior, prior_cov = self.prior(t_cap)
                    t0 = time.perf_counter()
                    try:
                        fix = self.localizer.localize(frame.image, prior=prior,
                                                      prior_cov=prior_cov)
                    except Exception as err:  # one bad frame must not end a live run
                        fix = self._failed(frame, err)
                    wall_ms = (time.perf_counter() - t0) * 1e3
                    ms = fix.compute_ms if fix.compute_ms > 0 else wall_ms
                    if self.clock.is_virtual:  # charge the compute time to virtual time
                        self.clock.sleep_until_ns(t_take + int(ms * 1e6))
                    verdict = self.handle(frame, t_cap, t_recv, fix, ms)
                    if self.views is not None:
                        self.views.on_fix(frame, t_cap, fix, verdict)
        except BaseException as err:
            self.state.fail(err)

    def _failed(self, frame: Frame, err: Exception) -> GeometricFix:
        with self.state.lock:
            n = self.counts["localizer_error"] + 1
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning("the localizer failed on frame %d (%d so far): %s: %s", frame.seq, n,
                        type(err).__name__, err,
                        extra=event("localizer_error", seq=frame.seq, count=n,
                                    error=type(err).__name__))
        return GeometricFix(False, "localizer_error")

    def prior(self, t_cap: int) -> tuple[Pose2D | None, np.ndarray | None]:
        """The fused estimate at the frame's capture time, in the map's label frame (see
        ``runtime.localizer.prior`` for when there is none)."""
        lc = self.rc.localizer
        if self.fusion is None or lc.prior == "none":
            return None, None
        if lc.prior == "geometric":
            t_geo = self.fusion.newest_fix_ns("geometric")
            if t_geo is None or t_cap - t_geo > s_to_ns(lc.prior_max_age_s):
                return None, None
        est = self.fusion.estimate_at(t_cap)
        if est is None:
            return None, None
        pose = est.pose
        if self.geo_offset is not None:
            pose = compose(pose, self.geo_offset)  # base -> camera
        return pose, np.asarray(est.covariance, dtype=float).reshape(3, 3)

    def covariance(self, cov: np.ndarray | None) -> np.ndarray:
        """The fix covariance (already scaled by the map's calibrated ``cov_scale``) with each
        sigma at least the floor."""
        lc = self.rc.localizer
        floor = np.array([lc.min_sigma_xy_m ** 2, lc.min_sigma_xy_m ** 2,
                          lc.min_sigma_yaw_rad ** 2])
        scale = 1.0 if lc.cov_scale is None else lc.cov_scale  # deprecated key (see config)
        c = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=float) * scale
        if c.shape != (3, 3):
            return c  # the fusion refuses it by reason
        d = np.diag(c)
        return c + np.diag(np.maximum(floor - np.where(np.isfinite(d), d, 0.0), 0.0))

    def _reject(self, reason: str) -> None:
        with self.state.lock:
            self.counts[reason] += 1

    def handle(self, frame: Frame, t_cap: int, t_recv: int, fix: GeometricFix,
               compute_ms: float) -> str:
        """Check one fix, feed it to the fusion, and publish it raw where asked; the verdict:
        ``fused``, ``accepted`` (not fused: no fusion, or beyond its gate) or the reason."""
        s, lc, lock = self.state.summary, self.rc.localizer, self.state.lock
        with lock:
            s.geometric_attempts += 1
            s.geometric_compute_ms.append(compute_ms)
        if not fix.accepted or fix.pose is None:
            self._reject(fix.reason or "rejected")
            return fix.reason or "rejected"
        pose = fix.pose
        bad = pose_problem(pose, self.rc.fusion.max_abs_m)
        if bad is not None:
            self._reject(bad)
            return bad
        if self.geo_offset is not None:
            pose = camera_to_base_2d(pose, self.geo_offset)
        now = self.clock.now_ns()
        t_lat = latency_start(now, t_cap, t_recv, self.max_plausible_age_ns)
        if now - t_lat > s_to_ns(lc.max_fix_age_s):
            self._reject("stale_age")
            return "stale_age"
        cov = self.covariance(fix.cov)
        bad = covariance_problem(cov)
        if bad is not None:
            self._reject(bad)
            return bad
        verdict = "accepted"
        if self.fusion is not None:
            res = self.fusion.add_fix(t_cap, pose, cov, source="geometric")
            if res.reason is not None:
                self._reject(res.reason)
                verdict = res.reason
                if res.reason not in ("gate",):
                    return verdict  # not a usable fix at all (bad covariance, out of order ...)
            else:
                verdict = "fused"
                with lock:
                    s.geometric_fused += 1
        with lock:
            s.geometric += 1
        if self.withheld():
            return verdict
        if self.fusion is None or self.rc.publish_raw:
            self.publish(PoseEstimate(
                t_cap, self.clock.name, pose.x, pose.y, pose.yaw,
                tuple(float(v) for v in cov.ravel()), max(0, now - t_lat), "geometric",
                frame.seq, "geometric", int(compute_ms * 1e6)))
        return verdict
