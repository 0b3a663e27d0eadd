"""The live pose runtime: camera -> preprocessing -> model -> pose, for every newest frame.

* The camera driver keeps only its newest frame. With ``runtime.overlap`` a grab thread takes
  it just before the model finishes the previous one (from running means of both times) and
  preprocesses it into one of three preallocated buffers; a one-slot mailbox between them
  means a slow model never builds a backlog: frames it could not take are dropped and counted
  (``dropped_stale``).
* Each pose carries the frame's capture time (``t_ns``, host clock) and the end-to-end latency
  (capture to publication).
* With fusion on, an odometry thread reads the base at ``fusion.odom_rate_hz`` and publishes the
  :class:`~youbotloc.infer.fusion.OdomFusion` estimate; CNN poses are its absolute fixes (and
  are still published raw when ``publish_raw``).
* With a geometric localizer (``runtime.localizer``, a
  :class:`~youbotloc.localize.api.Localizer`), a third thread localizes the newest frame
  against the map at whatever rate the CPU allows (frames it could not take are dropped,
  never queued), with the fused estimate at that frame's capture time as its prior. Accepted
  fixes go into the same filter with their own covariance, stamped at the capture time;
  rejected and stale ones are counted by reason. Every pose says which path produced it
  (``source``: ``cnn``, ``geometric``, ``fused``; ``fix_source`` of a fused pose: the path of
  the newest fix it rests on, or ``odometry``).
* Sinks are plugins (:mod:`youbotloc.infer.sinks`); systemd is told READY after the first pose,
  STATUS with fps and latency, WATCHDOG from the main loop and STOPPING on the way out.

Under a virtual clock (the fully simulated robot) everything that waits on the clock takes part
in virtual time, and the pipeline runs synchronously on the main thread. The localizer thread
takes part too and charges its wall-clock compute time to the virtual clock (it sleeps until
the frame's take time plus ``GeometricFix.compute_ms``), so its fixes arrive as late and as
seldom as they would live. ``compute_ns`` on every pose is wall-clock compute time in either
case.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from youbotloc import registry
from youbotloc.clock import Clock, Rate, participation, s_to_ns
from youbotloc.config import Config
from youbotloc.errors import (
    DeviceError,
    DeviceTimeoutError,
    ModelError,
    PluginError,
    SafetyError,
)
from youbotloc.geometry import compose
from youbotloc.infer.backends import RuntimeModel, open_model
from youbotloc.infer.fusion import OdomFusion, covariance_problem, pose_problem
from youbotloc.infer.notify import Notifier
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.youbot.kinematics import (
    camera_in_base,
    camera_pose_2d,
    camera_to_base_2d,
    mount_from_config,
)

if TYPE_CHECKING:
    from youbotloc.localize.api import GeometricFix, Localizer

log = logging.getLogger(__name__)

PoseCallback = Callable[[PoseEstimate], None]


@dataclass
class RunSummary:
    """What a run did. Latencies are capture-to-publication, in milliseconds."""

    poses: int = 0               # raw CNN poses computed
    fused: int = 0               # fused poses published
    geometric_attempts: int = 0  # frames the geometric localizer ran on
    geometric: int = 0           # geometric fixes accepted by the localizer, fresh and finite
    geometric_fused: int = 0     # of those, taken by the fusion
    geometric_skipped: int = 0   # frames the localizer never took (it was busy: newest only)
    #: geometric fixes that gave no pose, by reason: the localizer's (GeometricFix.reason),
    #: stale_age (captured longer ago than localizer.max_fix_age_s), localizer_error (it
    #: raised on the frame), and the fusion's
    #: (gate, out_of_order, non_finite, ...)
    geometric_rejected: dict[str, int] = field(default_factory=dict)
    cnn_rejected: dict[str, int] = field(default_factory=dict)       # by the fusion, by reason
    odometry_rejected: dict[str, int] = field(default_factory=dict)  # by the fusion, by reason
    filter_resets: int = 0       # the fusion state went non-finite and restarted
    geometric_rate_hz: float = 0.0
    #: wall-clock compute per call (time.perf_counter), also under a virtual clock
    cnn_compute_ms_mean: float = 0.0
    geometric_compute_ms_mean: float = 0.0
    geometric_compute_ms_p95: float = 0.0
    frames_seen: int = 0         # frames taken from the camera
    dropped_stale: int = 0       # frames never processed because newer ones came first
    camera_dropped: int = 0      # frames the camera driver itself lost
    rejected_fixes: int = 0      # CNN fixes the fusion gate refused
    guard_blocked: int = 0       # poses withheld because the arm left the viewing pose
    sink_dropped: int = 0        # poses a slow sink replaced by newer ones
    seconds: float = 0.0         # run time on the runtime's clock
    wall_seconds: float = 0.0
    fps: float = 0.0             # CNN poses per second (runtime clock)
    latency_mean_ms: float = 0.0
    latency_p50_ms: float = 0.0
    latency_p95_ms: float = 0.0
    latency_max_ms: float = 0.0
    backend: str = ""
    model_sha256: str = ""       # SHA-256 of the model file (RuntimeModel.sha256)
    stop_reason: str = ""
    #: the most recent latencies (percentiles come from these; bounded for a long-running service)
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000),
                                       repr=False)
    _lat_sum: float = field(default=0.0, repr=False)
    _cnn_ms_sum: float = field(default=0.0, repr=False)
    geometric_compute_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000),
                                               repr=False)

    def add_latency(self, ms: float) -> None:
        self.latencies_ms.append(ms)
        self._lat_sum += ms
        self.latency_max_ms = max(self.latency_max_ms, ms)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("latencies_ms", "_lat_sum", "_cnn_ms_sum",
                                  "geometric_compute_ms")}

    def line(self) -> str:
        return (f"{self.poses} poses in {self.seconds:.1f} s ({self.fps:.1f} fps), latency "
                f"{self.latency_mean_ms:.1f} ms mean / {self.latency_p95_ms:.1f} ms p95, "
                f"{self.dropped_stale} stale frames dropped, {self.fused} fused, "
                f"{self.rejected_fixes} fixes rejected"
                + (f", {self.geometric_line()}" if self.geometric_attempts else ""))

    def geometric_line(self) -> str:
        """``geometric 4.1/s: 30 of 41 fused, rejected too_few_inliers 6, stale_age 1``."""
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.geometric_rejected.items()))
        return (f"geometric {self.geometric_rate_hz:.1f}/s: {self.geometric_fused} of "
                f"{self.geometric_attempts} fused" + (f", rejected {rej}" if rej else ""))


class _Mailbox:
    """One slot: put replaces (and returns) the item not yet taken."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: Any = None
        self.closed = False

    def put(self, item: Any) -> Any:
        with self._cond:
            old, self._item = self._item, item
            self._cond.notify()
            return old

    def get(self, timeout: float) -> Any:
        with self._cond:
            if self._item is None and not self.closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            if item is not None:
                self._cond.notify_all()
            return item

    def wait_empty(self, timeout: float) -> bool:
        """Wait until the item has been taken; True when empty."""
        with self._cond:
            if self._item is not None and not self.closed:
                self._cond.wait(timeout)
            return self._item is None

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class Runtime:
    """The running pipeline over devices that are already made (not yet opened).

    Args:
        cfg: the set-up (``runtime`` section used).
        clock: the host clock every stamp is on (``ctx.clock``).
        model: the loaded model.
        camera: a :class:`~youbotloc.interfaces.Camera`.
        sinks: pose sinks.
        base: the base driver, needed for fusion.
        arm: the arm driver, for the pose guard (``None``: guard off).
        fusion: fuse with odometry (needs ``base``).
        localizer: a geometric map localizer (``runtime.localizer`` sets its thread up).
        notifier: systemd notifier (default: from the environment).
        on_pose: called with every published pose (raw and fused), on the publishing thread.
        stop_event: set it to end the run cleanly.
    """

    first_frame_timeout_s = 10.0
    grab_timeout_s = 0.25
    #: a frame stamp older than this is a recorded time, not a capture just now
    max_plausible_age_ns = 10_000_000_000

    def __init__(self, cfg: Config, clock: Clock, model: RuntimeModel, camera: Any,
                 sinks: Sequence[Any], *, base: Any = None, arm: Any = None,
                 fusion: bool = False, localizer: Localizer | None = None,
                 notifier: Notifier | None = None, on_pose: PoseCallback | None = None,
                 stop_event: threading.Event | None = None) -> None:
        self.cfg = cfg
        self.rc = cfg.runtime
        self.clock = clock
        self.model = model
        self.camera = camera
        self.sinks = list(sinks)
        self.base = base
        self.arm = arm
        self.fusion = OdomFusion(self.rc.fusion) if fusion else None
        if fusion and base is None:
            raise ModelError("fusion needs a base driver for odometry")
        self.notifier = notifier if notifier is not None else Notifier()
        self.on_pose = on_pose
        self.stop_event = stop_event or threading.Event()
        self.summary = RunSummary(backend=model.backend.describe(), model_sha256=model.sha256)
        self._lock = threading.Lock()
        self._guard: Any = None
        self._guard_ok = True
        self._last_seq = -1
        self._errors: list[BaseException] = []
        self._odom_warned = False
        self._stopping_sent = False
        # just-in-time preprocessing (perf_counter seconds): when the model call in progress
        # started, and running means of the model call and of preprocessing
        self._infer_start: float | None = None
        self._ema_infer_s = 0.0
        self._ema_pre_s = 0.0
        self._infer_done = threading.Event()
        self.localizer = localizer
        self._geo_box = _Mailbox()
        self._geo_counts: Counter[str] = Counter()
        self._cnn_counts: Counter[str] = Counter()  # CNN outputs refused before the fusion
        self._offset_from = ""
        self._cam_offset = self._camera_offset(self.model.facts.label_frame)
        self._geo_offset = (self._camera_offset(localizer.label_frame)
                            if localizer is not None else None)
        self._status_geo = (0, 0)  # (attempts, fused) at the last STATUS

    def _camera_offset(self, label_frame: str) -> Pose2D | None:
        """The camera's planar pose in the base frame when a path locates the camera.

        Published poses are of ``base_link`` (what ROS users and the fusion with wheel
        odometry need); camera poses (the thesis's TF step, and camera-frame maps) are moved
        back to the base by ``runtime.camera_offset``: ``auto`` takes the model file's
        ``T_base_cam`` of the training data, or the config's mount at the model's viewing pose
        for files that do not record it; ``model`` / ``config`` name the source explicitly;
        ``none`` publishes camera poses.
        """
        if label_frame != "camera":
            return None
        facts, how = self.model.facts, self.rc.camera_offset
        if how == "none":
            self._offset_from = "none"
            return None
        if how == "model" and facts.camera_in_base is None:
            raise ModelError("runtime.camera_offset is 'model' but the model file records no "
                             "camera_in_base (T_base_cam): use 'config'")
        if how != "config" and facts.camera_in_base is not None:
            t_bc = np.asarray(facts.camera_in_base, dtype=float).reshape(4, 4)
            self._offset_from = "the model file's T_base_cam"
        else:
            q = (tuple(self.cfg.arm_poses["viewing"]) if how == "config" else
                 facts.arm_viewing_pose or tuple(self.cfg.arm_poses["viewing"]))
            t_bc = camera_in_base(q, mount_from_config(self.cfg.camera_mount))
            self._offset_from = "the config's camera_mount at the viewing pose"
        return camera_pose_2d(t_bc)

    def _check_offset_source(self, frame: Frame) -> None:
        """Issue 13: real frames moved by a simulated arm's camera offset, with no word.

        With ``camera_offset: auto``, frames that are not the simulator's (a replay, a real
        camera) beside a simulated arm mean the camera -> base offset is the simulated arm's,
        not the rig's that took the frames: say so once, and how to choose on purpose.
        """
        off = self._cam_offset or self._geo_offset
        if off is None or self.rc.camera_offset != "auto":
            return
        sim_frames = frame.stamp_source == "sim" and self.cfg.camera.plugin == "sim"
        if sim_frames or self.cfg.arm.plugin != "sim":
            return
        log.warning(
            "the frames are not the simulator's (camera %r, stamps %r) but the arm is simulated: "
            "camera poses are moved to base_link by a simulated arm's camera offset "
            "(%.3f m, %s). Set runtime.camera_offset: model or config to use it on purpose, or "
            "none to publish camera poses", self.cfg.camera.plugin, frame.stamp_source,
            float(np.hypot(off.x, off.y)), self._offset_from)

    # -- publishing ----------------------------------------------------------------------
    def _publish(self, pose: PoseEstimate) -> None:
        for s in self.sinks:
            try:
                s.publish(pose)
            except Exception as err:  # a broken third-party sink must not stop the loop
                log.warning("sink %s failed: %s", type(s).__name__, err)
        if self.on_pose is not None:
            self.on_pose(pose)

    # -- pose guard ----------------------------------------------------------------------
    def _guard_setup(self) -> None:
        mode = self.rc.pose_guard.mode
        if mode == "off" or self.arm is None:
            return
        from youbotloc.arm_pose.guard import PoseGuard
        ref = self.model.facts.arm_viewing_pose
        if ref is None:
            ref = tuple(self.cfg.arm_poses["viewing"])
            log.warning("the model does not record its arm viewing pose: checking against the "
                        "config's 'viewing' pose")
        self._guard = PoseGuard.from_config(self.arm, ref, self.rc.pose_guard, self.clock)
        res = self._guard_read()
        if res is not None and not res.ok:
            if mode == "refuse":
                raise SafetyError(f"pose guard: {res.message}")
            self._guard_ok = False

    def _guard_read(self) -> Any:
        assert self._guard is not None
        try:
            return self._guard.check_state(self.arm.read())
        except DeviceError as err:
            log.warning("pose guard: cannot read the arm: %s", err)
            return None

    def _guard_poll(self) -> None:
        if self._guard is None:
            return
        res = self._guard_read()
        if res is not None:
            self._guard_ok = bool(res.ok)

    def _withheld(self) -> bool:
        return not self._guard_ok and self.rc.pose_guard.mode == "refuse"

    # -- odometry thread -----------------------------------------------------------------
    def _odom_time(self, t_ns: int, clock_name: str) -> int:
        if clock_name == self.clock.name:
            return t_ns
        if not self._odom_warned:
            log.info("odometry stamps are on clock %r: using receipt time on %r", clock_name,
                     self.clock.name)
            self._odom_warned = True
        return self.clock.now_ns()

    def _odom_loop(self) -> None:
        assert self.fusion is not None
        errors_in_row = 0
        try:
            with participation(self.clock):
                rate = Rate(self.clock, self.rc.fusion.odom_rate_hz)
                while not self.stop_event.is_set():
                    try:
                        sample = self.base.read()
                        errors_in_row = 0
                    except DeviceError as err:
                        errors_in_row += 1
                        if errors_in_row in (1, 10) or errors_in_row % 100 == 0:
                            log.warning("odometry read failed (%d in a row): %s",
                                        errors_in_row, err)
                        rate.sleep()
                        continue
                    od = sample.odometry
                    t = self._odom_time(od.t_ns, od.clock)
                    fused = self.fusion.add_odometry(t, Pose2D(od.x, od.y, od.yaw))
                    if fused is not None and not self._withheld():
                        now = self.clock.now_ns()
                        pose = PoseEstimate(t, self.clock.name, fused.pose.x, fused.pose.y,
                                            fused.pose.yaw, fused.covariance,
                                            max(0, now - t), "fused", -1,
                                            self._fix_source(t))
                        with self._lock:
                            self.summary.fused += 1
                        for s in self.sinks:
                            pm = getattr(s, "publish_map_odom", None)
                            if pm is not None:
                                pm(t, fused.map_odom)
                        self._publish(pose)
                    rate.sleep()
        except BaseException as err:
            self._errors.append(err)
            self.stop_event.set()

    def _fix_source(self, t_ns: int) -> str:
        assert self.fusion is not None
        last = self.fusion.last_fix
        if last is None:
            return "odometry"
        if t_ns - last[0] > s_to_ns(self.rc.fusion.odometry_only_after_s):
            return "odometry"
        return last[1]

    # -- geometric localizer thread -----------------------------------------------------
    def _start_localizer(self, stack: ExitStack) -> None:
        if self.localizer is None:
            return
        gt = threading.Thread(target=self._geo_loop, name="localizer", daemon=True)
        gt.start()
        stack.callback(gt.join, 5.0)
        stack.callback(self._geo_box.close)
        stack.callback(self.stop_event.set)  # LIFO: runs before the join

    def _offer_geometric(self, frame: Frame, t_cap: int, t_recv: int) -> None:
        """Hand the newest frame to the localizer thread; one it never took is dropped."""
        if self.localizer is None:
            return
        if self._geo_box.put((frame, t_cap, t_recv)) is not None:
            with self._lock:
                self.summary.geometric_skipped += 1

    def _geo_take(self) -> tuple[Frame, int, int] | None:
        if not self.clock.is_virtual:
            item = self._geo_box.get(self.grab_timeout_s)
            return item if item is not None else None
        # virtual time: wait by sleeping on the clock, so time moves while nothing is to do
        while not self.stop_event.is_set() and not self._geo_box.closed:
            item = self._geo_box.get(0.0)
            if item is not None:
                return item  # type: ignore[no-any-return]
            self.clock.sleep_ns(self.geo_poll_ns)
        return None

    #: how often the localizer looks for a new frame under a virtual clock
    geo_poll_ns = 5_000_000

    def _geo_loop(self) -> None:
        assert self.localizer is not None
        lc = self.rc.localizer
        min_period = s_to_ns(1.0 / lc.max_rate_hz) if lc.max_rate_hz > 0 else 0
        last_start: int | None = None
        try:
            with participation(self.clock):
                while not self.stop_event.is_set():
                    if min_period and last_start is not None:
                        self.clock.sleep_until_ns(last_start + min_period)
                    item = self._geo_take()
                    if item is None:
                        continue
                    frame, t_cap, t_recv = item
                    t_take = last_start = self.clock.now_ns()
                    prior, prior_cov = self._geo_prior(t_cap)
                    t0 = time.perf_counter()
                    try:
                        fix = self.localizer.localize(frame.image, prior=prior,
                                                      prior_cov=prior_cov)
                    except Exception as err:  # one bad frame must not end a live run
                        fix = self._localizer_failed(frame, err)
                    wall_ms = (time.perf_counter() - t0) * 1e3
                    ms = fix.compute_ms if fix.compute_ms > 0 else wall_ms
                    if self.clock.is_virtual:  # charge the compute time to virtual time
                        self.clock.sleep_until_ns(t_take + int(ms * 1e6))
                    self._handle_geometric(frame, t_cap, t_recv, fix, ms)
        except BaseException as err:
            self._errors.append(err)
            self.stop_event.set()

    def _localizer_failed(self, frame: Frame, err: Exception) -> GeometricFix:
        from youbotloc.localize.api import GeometricFix
        with self._lock:
            n = self._geo_counts["localizer_error"] + 1
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning("the localizer failed on frame %d (%d so far): %s: %s", frame.seq, n,
                        type(err).__name__, err)
        return GeometricFix(False, "localizer_error")

    def _geo_prior(self, t_cap: int) -> tuple[Pose2D | None, np.ndarray | None]:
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
        if self._geo_offset is not None:
            pose = compose(pose, self._geo_offset)  # base -> camera
        return pose, np.asarray(est.covariance, dtype=float).reshape(3, 3)

    def _geo_cov(self, cov: np.ndarray | None) -> np.ndarray:
        """The fix covariance scaled by ``cov_scale`` with each sigma at least the floor."""
        lc = self.rc.localizer
        floor = np.array([lc.min_sigma_xy_m ** 2, lc.min_sigma_xy_m ** 2,
                          lc.min_sigma_yaw_rad ** 2])
        c = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=float) * lc.cov_scale
        if c.shape != (3, 3):
            return c  # the fusion refuses it by reason
        d = np.diag(c)
        return c + np.diag(np.maximum(floor - np.where(np.isfinite(d), d, 0.0), 0.0))

    def _geo_reject(self, reason: str) -> None:
        with self._lock:
            self._geo_counts[reason] += 1

    def _handle_geometric(self, frame: Frame, t_cap: int, t_recv: int, fix: GeometricFix,
                          compute_ms: float) -> None:
        s, lc = self.summary, self.rc.localizer
        with self._lock:
            s.geometric_attempts += 1
            s.geometric_compute_ms.append(compute_ms)
        if not fix.accepted or fix.pose is None:
            self._geo_reject(fix.reason or "rejected")
            return
        pose = fix.pose
        bad = pose_problem(pose, self.rc.fusion.max_abs_m)
        if bad is not None:
            self._geo_reject(bad)
            return
        if self._geo_offset is not None:
            pose = camera_to_base_2d(pose, self._geo_offset)
        now = self.clock.now_ns()
        # recorded stamps replayed as they are are not "now": age from the frame's receipt
        t_lat = t_cap if 0 <= now - t_cap < self.max_plausible_age_ns else t_recv
        if now - t_lat > s_to_ns(lc.max_fix_age_s):
            self._geo_reject("stale_age")
            return
        cov = self._geo_cov(fix.cov)
        bad = covariance_problem(cov)
        if bad is not None:
            self._geo_reject(bad)
            return
        if self.fusion is not None:
            res = self.fusion.add_fix(t_cap, pose, cov, source="geometric")
            if res.reason is not None:
                self._geo_reject(res.reason)
                if res.reason not in ("gate",):
                    return  # not a usable fix at all (bad covariance, out of order ...)
            else:
                with self._lock:
                    s.geometric_fused += 1
        with self._lock:
            s.geometric += 1
        if self._withheld():
            return
        if self.fusion is None or self.rc.publish_raw:
            self._publish(PoseEstimate(
                t_cap, self.clock.name, pose.x, pose.y, pose.yaw,
                tuple(float(v) for v in cov.ravel()), max(0, now - t_lat), "geometric",
                frame.seq, "geometric", int(compute_ms * 1e6)))

    # -- frames --------------------------------------------------------------------------
    def _take(self, timeout_s: float) -> tuple[Frame, int] | None:
        frame = self.camera.latest(timeout_s, newer_than=self._last_seq)
        if frame is None:
            return None
        t_recv = self.clock.now_ns()
        if self._last_seq >= 0 and frame.seq > self._last_seq + 1:
            self.summary.dropped_stale += frame.seq - self._last_seq - 1
        self._last_seq = frame.seq
        self.summary.frames_seen += 1
        return frame, t_recv

    def _grab_loop(self, mailbox: _Mailbox, free: list[np.ndarray]) -> None:
        """Prepare the next input just in time: when the model is about to finish the current
        frame, take the newest camera frame and preprocess it, so it is both as fresh as a
        sequential loop would take it and ready the moment the model is free. A frame is
        preprocessed once per model call, not once per camera frame."""
        try:
            while not self.stop_event.is_set():
                if not mailbox.wait_empty(self.grab_timeout_s):
                    continue
                with self._lock:
                    start, infer_s, pre_s = self._infer_start, self._ema_infer_s, self._ema_pre_s
                if start is not None:
                    wake = start + infer_s - pre_s - 0.0005
                    delay = wake - time.perf_counter()
                    if delay > 0:
                        self._infer_done.wait(min(delay, self.grab_timeout_s))
                        continue  # re-check: the model may have finished early
                got = self._take(self.grab_timeout_s)
                if got is None:
                    if self._camera_finished():
                        return  # the mailbox closes: the main loop ends after the last frame
                    continue
                frame, t_recv = got
                with self._lock:
                    buf = free.pop()
                t0 = time.perf_counter()
                self.model.preprocess(frame.image, buf)
                dt = time.perf_counter() - t0
                with self._lock:
                    self._ema_pre_s += 0.1 * (dt - self._ema_pre_s)
                old = mailbox.put((frame, t_recv, buf))
                if old is not None:
                    with self._lock:
                        self.summary.dropped_stale += 1
                        free.append(old[2])
        except BaseException as err:
            self._errors.append(err)
            self.stop_event.set()
        finally:
            mailbox.close()

    def _camera_finished(self) -> bool:
        """A finite source (a replayed session or video) delivered its last frame."""
        return bool(getattr(self.camera, "finished", False))

    def _capture_time(self, frame: Frame, t_recv: int) -> int:
        """The frame's capture time on the runtime's clock (receipt time for another clock)."""
        return frame.t_ns if frame.clock == self.clock.name else t_recv

    def _process(self, frame: Frame, t_recv: int, buf: np.ndarray) -> PoseEstimate | None:
        """The CNN pose of one frame; ``None`` (counted) when the model's output is not a
        finite pose."""
        c0 = time.perf_counter()
        out = self.model.backend.infer(buf)
        try:
            x, y, yaw = self.model.decode(out)
        except ModelError as err:  # decode's gate (OutputRejected: non_finite, absurd_position)
            reason = str(getattr(err, "reason", "non_finite"))
            self._cnn_counts[reason] += 1
            n = self._cnn_counts[reason]
            if n in (1, 10, 100) or n % 1000 == 0:
                log.warning("frame %d: %s (%d so far): not published", frame.seq, err, n)
            return None
        compute_ns = int((time.perf_counter() - c0) * 1e9)
        if self._cam_offset is not None:
            b = camera_to_base_2d(Pose2D(x, y, yaw), self._cam_offset)
            x, y, yaw = b.x, b.y, b.yaw
        now = self.clock.now_ns()
        t0 = self._capture_time(frame, t_recv)
        # recorded stamps replayed as they are (replay camera, timestamps: source) are not
        # "now": the latency is then counted from when the frame was taken from the camera
        t_lat = t0 if 0 <= now - t0 < self.max_plausible_age_ns else t_recv
        f = self.rc.fusion
        cov = (f.cnn_sigma_xy_m ** 2, 0.0, 0.0, 0.0, f.cnn_sigma_xy_m ** 2, 0.0,
               0.0, 0.0, f.cnn_sigma_yaw_rad ** 2)
        return PoseEstimate(t0, self.clock.name, x, y, yaw, cov, max(0, now - t_lat), "cnn",
                            frame.seq, "cnn", compute_ns)

    def _handle_pose(self, pose: PoseEstimate | None) -> None:
        if pose is None:
            return
        s = self.summary
        s.poses += 1
        s.add_latency(pose.latency_ns / 1e6)
        s._cnn_ms_sum += pose.compute_ns / 1e6
        if self.fusion is not None:
            res = self.fusion.add_fix(pose.t_ns, Pose2D(pose.x, pose.y, pose.yaw),
                                      source="cnn")
            if res.outcome == "rejected":
                s.rejected_fixes += 1
                log.debug("fix rejected (d2 %.1f)", res.mahalanobis2)
        if pose_problem(Pose2D(pose.x, pose.y, pose.yaw), self.rc.fusion.max_abs_m):
            return  # the model gave NaN or nonsense: counted by the fusion, never published
        if self._withheld():
            s.guard_blocked += 1
            return
        if self.fusion is None or self.rc.publish_raw:
            self._publish(pose)

    # -- status --------------------------------------------------------------------------
    def _status_text(self, window: list[float], window_s: float) -> str:
        s = self.summary
        fps = len(window) / window_s if window_s > 0 else 0.0
        lat = float(np.mean(window)) if window else 0.0
        p95 = float(np.percentile(window, 95)) if window else 0.0
        txt = (f"{fps:.1f} fps, latency {lat:.1f} ms (p95 {p95:.1f}), "
               f"{s.dropped_stale} stale dropped, model {self.model.short_hash}")
        if self.fusion is not None:
            txt += f", fusion {'on' if self.fusion.initialized else 'waiting'}, " \
                   f"{s.rejected_fixes} fixes rejected"
            bad = sum(self.fusion.refusals()[0].values())
            if bad:
                txt += f", {bad} odometry samples refused"
            if self.fusion.resets:
                txt += f", {self.fusion.resets} filter resets"
        if self._cnn_counts:
            txt += (f", {sum(self._cnn_counts.values())} CNN outputs refused ("
                    + ", ".join(f"{k} {v}" for k, v in sorted(self._cnn_counts.items())) + ")")
        if self.localizer is not None:
            with self._lock:
                att, fused = s.geometric_attempts, s.geometric_fused
                rej = dict(self._geo_counts)
            a0, f0 = self._status_geo
            self._status_geo = (att, fused)
            rate = (att - a0) / window_s if window_s > 0 else 0.0
            txt += f", geometric {rate:.1f}/s ({fused - f0} fused"
            if rej:
                txt += ", rejected " + ", ".join(f"{k} {v}" for k, v in sorted(rej.items()))
            txt += ")"
        if self._withheld():
            txt += ", ARM OFF VIEWING POSE: poses withheld"
        return txt

    # -- main ----------------------------------------------------------------------------
    def run(self, seconds: float | None = None) -> RunSummary:
        """Run until ``seconds`` (runtime clock) pass or :attr:`stop_event` is set."""
        with ExitStack() as stack:
            self.camera.open()
            stack.callback(self.camera.close)
            for s in self.sinks:
                if hasattr(s, "primary_source"):
                    s.primary_source = "fused" if self.fusion is not None else "cnn"
                if hasattr(s, "synchronous") and self._offline():
                    s.synchronous = True
                s.open()
                stack.callback(s.close)
            if self.arm is not None:
                self.arm.open()
                stack.callback(self.arm.close)
            if self.base is not None:
                self.base.open()
                stack.callback(self.base.close)
            stack.callback(self._finish_notify)
            with participation(self.clock):
                self._start_odometry(stack)  # odometry flows before the first fix
                self._start_localizer(stack)
                with self.notifier.keepalive():
                    self._guard_setup()
                    first = self._take(self.first_frame_timeout_s)
                self._run_loop(first, seconds, stack)
        if self._errors:
            raise self._errors[0]
        return self._summarise()

    def _offline(self) -> bool:
        """Not bound to real time (virtual clock, or a replay that waits for the consumer):
        nothing is gained by dropping, so sinks write every pose."""
        cam_cfg = getattr(self.camera, "config", None)
        return self.clock.is_virtual or getattr(cam_cfg, "realtime", True) is False

    def _finish_notify(self) -> None:
        if not self._stopping_sent:
            self._stopping_sent = True
            self.notifier.stopping()

    def _start_odometry(self, stack: ExitStack) -> None:
        if self.fusion is not None:
            ot = threading.Thread(target=self._odom_loop, name="odometry", daemon=True)
            ot.start()
            stack.callback(ot.join, 5.0)
            stack.callback(self.stop_event.set)  # LIFO: runs before the join

    def _run_loop(self, first: tuple[Frame, int] | None, seconds: float | None,
                  stack: ExitStack) -> None:
        clock, rc, s = self.clock, self.rc, self.summary
        wall0 = time.monotonic()
        if first is None:
            raise DeviceTimeoutError(f"the camera gave no frame in {self.first_frame_timeout_s:.0f}"
                                     " s")
        frame, t_recv = first
        h, w = frame.image.shape[:2]
        self.model.facts.check_frame(w, h)
        eye, want = frame.meta.get("eye"), self.model.facts.camera.get("eye")
        if eye and want and eye != want:
            raise ModelError(f"the model was trained on the {want} eye but the camera gives the "
                             f"{eye} eye: set camera.params.eye: {want}")
        self._check_offset_source(frame)
        size = getattr(self.localizer, "image_size", None)
        if size is not None and tuple(size) != (w, h):
            raise ModelError(f"the map was built from {size[0]}x{size[1]} frames but the camera "
                             f"gives {w}x{h}: configure the camera like the mapping session")
        fast = self.model.check_preprocessing(frame.image)
        log.info("model %s (%s), input %dx%d from %dx%d frames, %s preprocessing",
                 self.model.path, self.model.backend.describe(), self.model.facts.input_width,
                 self.model.facts.input_height, w, h, "fast" if fast else "reference")
        bufs = [self.model.preprocessor.new_buffer() for _ in range(3)]
        t_start = clock.now_ns()
        t_end = t_start + s_to_ns(seconds) if seconds is not None else None
        t_pre = time.perf_counter()
        x0 = self.model.preprocess(frame.image, bufs[0])
        self._offer_geometric(frame, self._capture_time(frame, t_recv), t_recv)
        t_inf = time.perf_counter()
        first_pose = self._process(frame, t_recv, x0)
        self._ema_pre_s = t_inf - t_pre
        self._ema_infer_s = time.perf_counter() - t_inf
        self._handle_pose(first_pose)
        self.notifier.ready(status=f"running: {self.model.backend.describe()}")

        overlap = rc.overlap and not clock.is_virtual
        mailbox = _Mailbox()
        free = list(bufs)  # grab thread takes, main loop gives back (3: one each + mailbox)
        if overlap:
            gt = threading.Thread(target=self._grab_loop, args=(mailbox, free), name="grab",
                                  daemon=True)
            gt.start()
            stack.callback(gt.join, 5.0)
            stack.callback(self.stop_event.set)

        wd_ns = self.notifier.watchdog_interval_ns if rc.watchdog else 0
        status_ns = s_to_ns(rc.status_interval_s)
        guard_ns = s_to_ns(rc.pose_guard.check_interval_s)
        stall_ns = s_to_ns(rc.stall_timeout_s)
        now = clock.now_ns()
        next_wd, next_status, next_guard = now, now + status_ns, now + guard_ns
        last_frame_ns = now
        window: list[float] = []
        window_t0 = now
        if wd_ns:
            self.notifier.watchdog()
            next_wd = now + wd_ns
        while not self.stop_event.is_set():
            now = clock.now_ns()
            if t_end is not None and now >= t_end:
                s.stop_reason = "time"
                break
            if overlap:
                item = mailbox.get(self.grab_timeout_s)
                if item is None and mailbox.closed:
                    if self._camera_finished():
                        s.stop_reason = "end of input"
                    break
            else:
                got = self._take(self.grab_timeout_s)
                item = None
                if got is not None:
                    item = (got[0], got[1], self.model.preprocess(got[0].image, bufs[0]))
                elif self._camera_finished():
                    s.stop_reason = "end of input"
                    break
            now = clock.now_ns()
            if item is not None:
                frame, t_recv, buf = item
                self._offer_geometric(frame, self._capture_time(frame, t_recv), t_recv)
                t_inf = time.perf_counter()
                with self._lock:
                    self._infer_start = t_inf
                    self._infer_done.clear()
                pose = self._process(frame, t_recv, buf)
                with self._lock:
                    dt = time.perf_counter() - t_inf
                    self._ema_infer_s += 0.1 * (dt - self._ema_infer_s)
                    self._infer_start = None
                    self._infer_done.set()
                if overlap:
                    with self._lock:
                        free.append(buf)
                self._handle_pose(pose)
                if pose is not None:
                    window.append(pose.latency_ns / 1e6)
                last_frame_ns = now = clock.now_ns()
            elif now - last_frame_ns > stall_ns:
                raise DeviceTimeoutError(f"the camera gave no frame for {rc.stall_timeout_s:g} s")
            if wd_ns and now >= next_wd:
                self.notifier.watchdog()
                next_wd = now + wd_ns
            if now >= next_guard:
                self._guard_poll()
                next_guard = now + guard_ns
            if now >= next_status:
                txt = self._status_text(window, (now - window_t0) / 1e9)
                self.notifier.status(txt)
                log.info("%s", txt)
                window, window_t0, next_status = [], now, now + status_ns
        else:
            s.stop_reason = s.stop_reason or "stopped"
        self._finish_notify()
        s.seconds = (clock.now_ns() - t_start) / 1e9
        s.wall_seconds = time.monotonic() - wall0

    def _summarise(self) -> RunSummary:
        s = self.summary
        lat = np.asarray(s.latencies_ms) if s.latencies_ms else np.zeros(1)
        s.latency_mean_ms = s._lat_sum / s.poses if s.poses else 0.0
        s.latency_p50_ms = float(np.percentile(lat, 50))
        s.latency_p95_ms = float(np.percentile(lat, 95))
        s.fps = s.poses / s.seconds if s.seconds > 0 else 0.0
        s.camera_dropped = int(getattr(getattr(self.camera, "stats", None), "dropped", 0) or 0)
        if self.fusion is not None:
            f = self.fusion
            s.rejected_fixes = f.rejected
            odo, fixes = f.refusals()
            s.cnn_rejected = dict(Counter(fixes.get("cnn", {})) + self._cnn_counts)
            s.odometry_rejected = odo
            s.filter_resets = f.resets
        else:
            s.cnn_rejected = dict(self._cnn_counts)
        with self._lock:
            s.geometric_rejected = dict(self._geo_counts)
            geo_ms = np.asarray(s.geometric_compute_ms)
        s.cnn_compute_ms_mean = s._cnn_ms_sum / s.poses if s.poses else 0.0
        if geo_ms.size:
            s.geometric_compute_ms_mean = float(geo_ms.mean())
            s.geometric_compute_ms_p95 = float(np.percentile(geo_ms, 95))
        s.geometric_rate_hz = s.geometric_attempts / s.seconds if s.seconds > 0 else 0.0
        s.sink_dropped = sum(int(getattr(k, "dropped", 0)) for k in self.sinks)
        return s


def open_localizer(cfg: Config) -> Localizer:
    """The map localizer ``runtime.localizer`` names (its map checked against ``map_sha256``).

    ``threads`` sets OpenCV's thread count (process-wide) before the map is opened.
    """
    lc = cfg.runtime.localizer
    if lc.map is None:
        raise ModelError("runtime.localizer: no map file (set runtime.localizer.map or --map)")
    try:
        from youbotloc.localize.localizer import MapLocalizer
    except ImportError as err:
        raise PluginError(f"the map localizer is not available in this install: {err}") from err
    if lc.threads:
        import cv2
        cv2.setNumThreads(lc.threads)
    return MapLocalizer.open(lc.map, expect_sha256=lc.map_sha256)


def run_live(cfg: Config, ctx: registry.DeviceContext, model_path: str | Path | None = None, *,
             seconds: float | None = None, fusion: bool | None = None,
             localizer: bool | None = None,
             on_pose: PoseCallback | None = None, backend: str | None = None,
             device: str | None = None, stop_event: threading.Event | None = None,
             notifier: Notifier | None = None) -> RunSummary:
    """Load the model, make the devices and sinks the config names, and run the live loop.

    Args:
        cfg: the set-up (``camera``, ``base`` and ``arm`` sections, ``sinks``, ``runtime``).
        ctx: the device context (``youbotloc.cli.common.make_context(cfg)``).
        model_path: the model file (default ``runtime.model``): torch or ONNX.
        seconds: stop after this long on ``ctx.clock`` (default: until stopped).
        fusion: fuse with odometry (default ``runtime.fusion.enabled``).
        localizer: run the geometric map localizer (default ``runtime.localizer.enabled``).
        on_pose: called with every published pose (raw ``"cnn"`` and ``"fused"``).
        backend: ``torch``, ``onnxruntime`` or ``auto`` (default ``runtime.backend``).
        device: ``cpu``, ``cuda`` or ``auto`` (default ``runtime.device``).
        stop_event: set it from another thread (or a signal handler) to stop cleanly.
        notifier: the systemd notifier (default: from ``NOTIFY_SOCKET``).

    Returns:
        the :class:`RunSummary` (poses, drops, fps, latency).
    """
    rc = cfg.runtime
    sinks = [registry.create("sink", s, ctx, ("sinks", i)) for i, s in enumerate(cfg.sinks)]
    for spec, sink in zip(cfg.sinks, sinks):  # fail before the (slow) model load
        check = getattr(type(sink), "check_available", None)
        reason = check() if callable(check) else None
        if reason:
            raise PluginError(f"sink {spec.plugin}: {reason}")
    notifier = notifier if notifier is not None else Notifier()
    with notifier.keepalive():
        model = open_model(model_path if model_path is not None else rc.model,
                           backend or rc.backend, device or rc.device, rc.fp16, rc.threads)
    loc: Any = None
    try:
        if rc.localizer.enabled if localizer is None else localizer:
            loc = open_localizer(cfg)
            log.info("map %s (sha256 %s), %s frames", rc.localizer.map,
                     getattr(loc, "sha256", "?"), getattr(loc, "label_frame", "?"))
        use_fusion = rc.fusion.enabled if fusion is None else fusion
        camera = registry.create("camera", cfg.camera, ctx)
        base = registry.create("base", cfg.base, ctx) if use_fusion else None
        arm = registry.create("arm", cfg.arm, ctx) if rc.pose_guard.mode != "off" else None
        rt = Runtime(cfg, ctx.clock, model, camera, sinks, base=base, arm=arm,
                     fusion=use_fusion, localizer=loc, notifier=notifier, on_pose=on_pose,
                     stop_event=stop_event)
        summary = rt.run(seconds)
    finally:
        if loc is not None and hasattr(loc, "close"):
            loc.close()
        model.close()
    log.info("%s", summary.line())
    return summary
