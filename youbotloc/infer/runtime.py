"""The live pose runtime: camera -> preprocessing -> model -> pose, for every newest frame.

:class:`Runtime` opens the devices and sinks and runs the main loop; the paths it runs live
beside it: :mod:`~youbotloc.infer.pipeline` (camera -> CNN), :mod:`~youbotloc.infer.odometry`
(base samples into the fusion), :mod:`~youbotloc.infer.geometric` (the map localizer thread)
and :mod:`~youbotloc.infer.summary` (the run's counters and the STATUS line).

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
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from youbotloc import registry
from youbotloc.arm_pose.guard import PoseGuard
from youbotloc.clock import Clock, participation, s_to_ns
from youbotloc.config import Config
from youbotloc.errors import (
    DeviceError,
    DeviceTimeoutError,
    ModelError,
    PluginError,
    SafetyError,
)
from youbotloc.infer.backends import RuntimeModel, open_model
from youbotloc.infer.events import log_camera_events, open_run_events
from youbotloc.infer.fusion import OdomFusion, pose_problem
from youbotloc.infer.geometric import GeometricThread
from youbotloc.infer.notify import Notifier
from youbotloc.infer.observer import RunObserver
from youbotloc.infer.odometry import OdometryFeed
from youbotloc.infer.pipeline import MAX_PLAUSIBLE_AGE_NS, Mailbox, Pipeline
from youbotloc.infer.summary import RunState, RunSummary, StatusLine
from youbotloc.interfaces import ArmDriver, BaseDriver, Camera, PoseSink
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.writers import event
from youbotloc.youbot.kinematics import (
    camera_in_base,
    camera_pose_2d,
    mount_from_config,
)

if TYPE_CHECKING:
    from youbotloc.localize.api import Localizer, MapGeometry
    from youbotloc.localize.localizer import MapLocalizer

__all__ = ["PoseCallback", "RunSummary", "Runtime", "open_localizer", "run_live"]

log = logging.getLogger(__name__)

PoseCallback = Callable[[PoseEstimate], None]


@dataclasses.dataclass
class _Duties:
    """When the loop's duties are next due (runtime clock, ns); the STATUS window's latencies."""

    wd_ns: int
    status_ns: int
    guard_ns: int
    next_wd: int
    next_status: int
    next_guard: int
    window_t0: int
    window: list[float] = dataclasses.field(default_factory=list)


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
        views: told what the run does (frames, poses, odometry, fixes, STATUS): the
            Foxglove views (:mod:`youbotloc.views`).
    """

    first_frame_timeout_s = 10.0
    grab_timeout_s = 0.25
    #: a frame stamp older than this is a recorded time, not a capture just now
    max_plausible_age_ns = MAX_PLAUSIBLE_AGE_NS

    def __init__(self, cfg: Config, clock: Clock, model: RuntimeModel, camera: Camera,
                 sinks: Sequence[PoseSink], *, base: BaseDriver | None = None,
                 arm: ArmDriver | None = None, fusion: bool = False,
                 localizer: Localizer | None = None, notifier: Notifier | None = None,
                 on_pose: PoseCallback | None = None,
                 stop_event: threading.Event | None = None,
                 views: RunObserver | None = None,
                 map_geometry: MapGeometry | None = None) -> None:
        self.cfg = cfg
        self.views = views
        self._map_geometry = map_geometry  # told to the views at the first frame's time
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
        self._state = RunState(self.summary, self.stop_event)
        self._guard: Any = None
        self._guard_ok = True
        self._stopping_sent = False
        self.localizer = localizer
        self._offset_from = ""
        self._cam_offset = self._camera_offset(self.model.facts.label_frame)
        self._geo_offset = (self._camera_offset(localizer.label_frame)
                            if localizer is not None else None)
        self._status = StatusLine()
        self._pipeline = Pipeline(camera, model, clock, self.rc.fusion, self._state,
                                  self._cam_offset, self.grab_timeout_s)
        self._geo = (GeometricThread(localizer, clock, self.rc, self.fusion, self._state,
                                     self._geo_offset, self._publish, self._withheld,
                                     self.grab_timeout_s, views)
                     if localizer is not None else None)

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
        t_bc, self._offset_from = self._t_base_cam(how)
        return camera_pose_2d(t_bc)

    def _t_base_cam(self, how: str = "auto") -> tuple[np.ndarray, str]:
        """The camera's pose in the base (4x4) and where it came from: the model file's
        ``T_base_cam`` (unless ``how`` is ``config``), else the config's mount at the viewing
        pose (the model's, or the config's with ``how: config``)."""
        facts = self.model.facts
        if how != "config" and facts.camera_in_base is not None:
            return (np.asarray(facts.camera_in_base, dtype=float).reshape(4, 4),
                    "the model file's T_base_cam")
        q = (tuple(self.cfg.arm_poses["viewing"]) if how == "config" else
             facts.arm_viewing_pose or tuple(self.cfg.arm_poses["viewing"]))
        return (camera_in_base(q, mount_from_config(self.cfg.camera_mount)),
                "the config's camera_mount at the viewing pose")

    def _check_offset_source(self, frame: Frame) -> None:
        """Warn of real frames moved by a simulated arm's camera offset, which would go unsaid.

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
                log.warning("sink %s failed: %s", type(s).__name__, err,
                            extra=event("sink_error", sink=type(s).__name__))
        if self.on_pose is not None:
            self.on_pose(pose)
        if self.views is not None:
            self.views.on_pose(pose)

    # -- pose guard ----------------------------------------------------------------------
    def _guard_setup(self) -> None:
        mode = self.rc.pose_guard.mode
        if mode == "off" or self.arm is None:
            return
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
        assert self._guard is not None and self.arm is not None
        try:
            return self._guard.check_state(self.arm.read())
        except DeviceError as err:
            log.warning("pose guard: cannot read the arm: %s", err,
                        extra=event("arm_error"))
            return None

    def _guard_poll(self) -> None:
        if self._guard is None:
            return
        res = self._guard_read()
        if res is not None:
            self._guard_ok = bool(res.ok)

    def _withheld(self) -> bool:
        return not self._guard_ok and self.rc.pose_guard.mode == "refuse"

    # -- CNN poses -----------------------------------------------------------------------
    def _handle_pose(self, pose: PoseEstimate | None) -> None:
        if pose is None:
            return
        s = self.summary
        s.add_cnn_pose(pose.latency_ns / 1e6, pose.compute_ns / 1e6)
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

    def _offer_geometric(self, frame: Frame, t_recv: int) -> None:
        if self.views is not None:
            self.views.on_frame(frame, self._pipeline.capture_time(frame, t_recv))
        if self._geo is not None:
            self._geo.offer(frame, self._pipeline.capture_time(frame, t_recv), t_recv)

    # -- status --------------------------------------------------------------------------
    def _status_text(self, window: list[float], window_s: float) -> str:
        return self._status.text(
            self.summary, window, window_s, model_hash=self.model.short_hash,
            fusion=self.fusion, cnn_counts=self._pipeline.cnn_counts,
            geometric=self._geo.progress() if self._geo is not None else None,
            withheld=self._withheld())

    # -- main ----------------------------------------------------------------------------
    def run(self, seconds: float | None = None) -> RunSummary:
        """Run until ``seconds`` (runtime clock) pass or :attr:`stop_event` is set."""
        for part in (self._pipeline, self._geo):  # the timeouts as set on this runtime
            if part is not None:
                part.grab_timeout_s = self.grab_timeout_s
                part.max_plausible_age_ns = self.max_plausible_age_ns
        with ExitStack() as stack:
            self._open_events(stack)
            # Under a virtual clock the run takes part from before the devices open, so a
            # capture thread cannot run time ahead while the sinks and the base open; it
            # leaves before they close, so their threads can wind down in virtual time.
            with participation(self.clock):
                self.camera.open()
                stack.callback(self.camera.close)
                offline = self._offline()
                for s in self.sinks:
                    s.primary_source = "fused" if self.fusion is not None else "cnn"
                    if offline:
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
                if self.views is not None:
                    self.views.open(offline=offline, t_base_cam=self._t_base_cam()[0])
                    stack.callback(self.views.close)
                self._start_odometry(stack)  # odometry flows before the first fix
                self._start_localizer(stack)
                with self.notifier.keepalive():
                    self._guard_setup()
                    first = self._pipeline.take(self.first_frame_timeout_s)
                self._run_loop(first, seconds, stack)
                if self._state.threads:
                    # the run is over: its threads stop before virtual time moves on (a fix
                    # or an odometry sample in progress is finished, no new one begins)
                    self.stop_event.set()
        if self._state.errors:
            raise self._state.errors[0]
        return self._summarise()

    def _open_events(self, stack: ExitStack) -> None:
        """``runtime.events`` (:mod:`youbotloc.infer.events`), open while the run lasts."""
        if self.rc.events is not None:
            open_run_events(stack, Path(self.rc.events), self.clock, self.summary,
                            f"run: model {self.model.short_hash}, "
                            f"{self.model.backend.describe()}",
                            model_sha256=self.model.sha256, fusion=self.fusion is not None,
                            localizer=self._geo is not None)

    def _offline(self) -> bool:
        """Not bound to real time (virtual clock, or a replay that waits for the consumer):
        nothing is gained by dropping, so sinks write every pose."""
        return self.clock.is_virtual or self.camera.waits_for_consumer

    def _finish_notify(self) -> None:
        if not self._stopping_sent:
            self._stopping_sent = True
            self.notifier.stopping()

    def _start_odometry(self, stack: ExitStack) -> None:
        if self.fusion is not None and self.base is not None:
            feed = OdometryFeed(self.base, self.fusion, self.clock, self.rc.fusion,
                                self._state, self.sinks, self._publish, self._withheld,
                                self.views)
            self._state.start_thread(stack, feed.loop, "odometry")

    def _start_localizer(self, stack: ExitStack) -> None:
        if self._geo is not None:
            self._state.start_thread(stack, self._geo.loop, "localizer",
                                     on_stop=self._geo.box.close)

    def _run_loop(self, first: tuple[Frame, int] | None, seconds: float | None,
                  stack: ExitStack) -> None:
        """The first frame (checks, warm-up, READY), then one newest frame after another until
        the time is up, the input ends or the run is stopped; the systemd duties between."""
        clock, rc, s, pipe = self.clock, self.rc, self.summary, self._pipeline
        wall0 = time.monotonic()
        t_start = self._first_frame(first)
        t_end = t_start + s_to_ns(seconds) if seconds is not None else None
        overlap = rc.overlap and not clock.is_virtual
        mailbox = Mailbox()
        if overlap:
            self._state.start_thread(stack, lambda: pipe.grab_loop(mailbox), "grab")
        stall_ns = s_to_ns(rc.stall_timeout_s)
        duties = self._duties_from(clock.now_ns())
        last_frame_ns = clock.now_ns()
        while not self.stop_event.is_set():
            now = clock.now_ns()
            if t_end is not None and now >= t_end:
                s.stop_reason = "time"
                break
            ended, item = self._next_item(overlap, mailbox)
            if ended:
                break
            now = clock.now_ns()
            if item is not None:
                frame, t_recv, buf = item
                self._offer_geometric(frame, t_recv)
                pose = pipe.infer(frame, t_recv, buf, overlap=overlap)
                self._handle_pose(pose)
                if pose is not None:
                    duties.window.append(pose.latency_ns / 1e6)
                last_frame_ns = now = clock.now_ns()
            elif now - last_frame_ns > stall_ns:
                raise DeviceTimeoutError(f"the camera gave no frame for {rc.stall_timeout_s:g} s")
            self._do_duties(now, duties)
        else:
            s.stop_reason = s.stop_reason or "stopped"
        self._finish_notify()
        s.seconds = (clock.now_ns() - t_start) / 1e9
        s.wall_seconds = time.monotonic() - wall0

    def _first_frame(self, first: tuple[Frame, int] | None) -> int:
        """Check the first frame against the model and the map, warm up on it, publish its
        pose and tell systemd READY; returns the runtime clock's time the run starts at."""
        if first is None:
            raise DeviceTimeoutError(f"the camera gave no frame in {self.first_frame_timeout_s:.0f}"
                                     " s")
        pipe = self._pipeline
        frame, t_recv = first
        pipe.check_camera(frame)
        self._check_offset_source(frame)
        pipe.prepare(frame, self.localizer)
        if self.views is not None and self._map_geometry is not None:
            self.views.on_map(self._map_geometry, frame.t_ns)  # a recording's scene at its start
        t_start = self.clock.now_ns()
        x0, pre_s = pipe.first(frame, t_recv)
        self._offer_geometric(frame, t_recv)
        t_inf = time.perf_counter()
        first_pose = pipe.process(frame, t_recv, x0)
        pipe.seed_timing(pre_s, time.perf_counter() - t_inf)
        self._handle_pose(first_pose)
        self.notifier.ready(status=f"running: {self.model.backend.describe()}")
        return t_start

    def _next_item(self, overlap: bool, mailbox: Mailbox) -> tuple[bool, Any]:
        """``(ended, item)``: the next prepared frame (None: none yet), or the input's end (the
        stop reason set when the camera says it finished)."""
        pipe = self._pipeline
        if overlap:
            item = mailbox.get(self.grab_timeout_s)
            if item is None and mailbox.closed:
                if pipe.camera_finished():
                    self.summary.stop_reason = "end of input"
                return True, None
            return False, item
        item = pipe.take_prepared()
        if item is None and pipe.camera_finished():
            self.summary.stop_reason = "end of input"
            return True, None
        return False, item

    def _duties_from(self, now: int) -> _Duties:
        rc = self.rc
        status_ns, guard_ns = s_to_ns(rc.status_interval_s), s_to_ns(rc.pose_guard.check_interval_s)
        d = _Duties(self.notifier.watchdog_interval_ns if rc.watchdog else 0, status_ns, guard_ns,
                    next_wd=now, next_status=now + status_ns, next_guard=now + guard_ns,
                    window_t0=now)
        if d.wd_ns:
            self.notifier.watchdog()
            d.next_wd = now + d.wd_ns
        return d

    def _do_duties(self, now: int, d: _Duties) -> None:
        """Between frames: the systemd watchdog, the arm pose guard and the STATUS line, each
        when it is due."""
        if d.wd_ns and now >= d.next_wd:
            self.notifier.watchdog()
            d.next_wd = now + d.wd_ns
        log_camera_events(self.camera)
        if now >= d.next_guard:
            self._guard_poll()
            d.next_guard = now + d.guard_ns
        if now >= d.next_status:
            txt = self._status_text(d.window, (now - d.window_t0) / 1e9)
            self.notifier.status(txt)
            log.info("%s", txt)
            if self.views is not None:
                self.views.on_status(now, txt)
            d.window, d.window_t0, d.next_status = [], now, now + d.status_ns

    def _summarise(self) -> RunSummary:
        with self._state.lock:
            self.summary.finish(
                camera_dropped=self.camera.stats.dropped, fusion=self.fusion,
                cnn_counts=self._pipeline.cnn_counts,
                geometric_counts=self._geo.counts if self._geo is not None else {},
                sinks=self.sinks)
        return self.summary


def open_localizer(cfg: Config) -> MapLocalizer:
    """The map localizer ``runtime.localizer`` names (its map checked against ``map_sha256``).

    ``threads`` sets OpenCV's thread count (process-wide) before the map is opened.
    """
    lc = cfg.runtime.localizer
    if lc.map is None:
        raise ModelError("runtime.localizer: no map file (set runtime.localizer.map or --map)")
    try:
        pass
    except ImportError as err:
        raise PluginError(f"the map localizer is not available in this install: {err}") from err
    loc_cfg = cfg.localizer
    if lc.threads is not None:
        log.warning("runtime.localizer.threads is deprecated: use localizer.threads")
        if loc_cfg.threads is None:
            loc_cfg = dataclasses.replace(loc_cfg, threads=lc.threads or None)
    if lc.cov_scale is not None:
        log.warning("runtime.localizer.cov_scale is deprecated: the map's calibrated cov_scale "
                    "applies (localizer.cov_scale overrides it); this one multiplies it still")
    return MapLocalizer.open(lc.map, expect_sha256=lc.map_sha256, config=loc_cfg)


def run_live(cfg: Config, ctx: registry.DeviceContext, model_path: str | Path | None = None, *,
             seconds: float | None = None, fusion: bool | None = None,
             localizer: bool | None = None,
             on_pose: PoseCallback | None = None, backend: str | None = None,
             device: str | None = None, stop_event: threading.Event | None = None,
             notifier: Notifier | None = None, views: RunObserver | None = None
             ) -> RunSummary:
    """Load the model, make the devices and sinks the config names, and run the live loop.

    Args:
        cfg: the set-up (``camera``, ``base`` and ``arm`` sections, ``sinks``, ``runtime``).
        ctx: the device context (:meth:`~youbotloc.registry.DeviceContext.for_config`).
        model_path: the model file (default ``runtime.model``): torch or ONNX.
        seconds: stop after this long on ``ctx.clock`` (default: until stopped).
        fusion: fuse with odometry (default ``runtime.fusion.enabled``).
        localizer: run the geometric map localizer (default ``runtime.localizer.enabled``).
        on_pose: called with every published pose (raw ``"cnn"`` and ``"fused"``).
        backend: ``torch``, ``onnxruntime`` or ``auto`` (default ``runtime.backend``).
        device: ``cpu``, ``cuda`` or ``auto`` (default ``runtime.device``).
        stop_event: set it from another thread (or a signal handler) to stop cleanly.
        notifier: the systemd notifier (default: from ``NOTIFY_SOCKET``).
        views: told what the run does, and the map (the Foxglove views).

    Returns:
        the :class:`RunSummary` (poses, drops, fps, latency).
    """
    rc = cfg.runtime
    sinks = [registry.create("sink", s, ctx, ("sinks", i)) for i, s in enumerate(cfg.sinks)]
    for spec, sink in zip(cfg.sinks, sinks):  # fail before the (slow) model load
        reason = type(sink).check_available()
        if reason:
            raise PluginError(f"sink {spec.plugin}: {reason}")
    notifier = notifier if notifier is not None else Notifier()
    with notifier.keepalive():
        model = open_model(model_path if model_path is not None else rc.model,
                           backend or rc.backend, device or rc.device, rc.fp16, rc.threads)
    loc: MapLocalizer | None = None
    try:
        if rc.localizer.enabled if localizer is None else localizer:
            loc = open_localizer(cfg)
            log.info("map %s (sha256 %s), %s frames", rc.localizer.map, loc.sha256,
                     loc.label_frame)
        use_fusion = rc.fusion.enabled if fusion is None else fusion
        camera = registry.create("camera", cfg.camera, ctx)
        base = registry.create("base", cfg.base, ctx) if use_fusion else None
        arm = registry.create("arm", cfg.arm, ctx) if rc.pose_guard.mode != "off" else None
        rt = Runtime(cfg, ctx.clock, model, camera, sinks, base=base, arm=arm,
                     fusion=use_fusion, localizer=loc, notifier=notifier, on_pose=on_pose,
                     stop_event=stop_event, views=views,
                     map_geometry=loc.geometry() if loc is not None and views else None)
        summary = rt.run(seconds)
    finally:
        if loc is not None:
            loc.close()
        model.close()
    log.info("%s", summary.line())
    return summary
