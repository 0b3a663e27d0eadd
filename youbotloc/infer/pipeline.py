"""The CNN path of the live runtime: camera -> preprocessing -> model -> raw pose.

The camera driver keeps only its newest frame. With ``runtime.overlap`` a grab thread takes it
just before the model finishes the previous one (from running means of both times) and
preprocesses it into one of three preallocated buffers; a one-slot :class:`Mailbox` between
them means a slow model never builds a backlog: frames it could not take are dropped and
counted (``dropped_stale``). Each pose carries the frame's capture time (``t_ns``, host clock)
and the end-to-end latency (capture to publication).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from youbotloc.clock import Clock
from youbotloc.errors import ModelError
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.summary import RunState
from youbotloc.interfaces import Camera
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.writers import event
from youbotloc.youbot.kinematics import camera_to_base_2d

if TYPE_CHECKING:
    from youbotloc.config.runtime import FusionConfig
    from youbotloc.localize.api import Localizer

log = logging.getLogger(__name__)

#: a frame stamp older than this is a recorded time, not a capture just now
MAX_PLAUSIBLE_AGE_NS = 10_000_000_000

#: (frame, receipt time on the runtime clock, preprocessed input)
Item = tuple[Frame, int, np.ndarray]


def latency_start(now: int, t_cap: int, t_recv: int,
                  max_age_ns: int = MAX_PLAUSIBLE_AGE_NS) -> int:
    """Where a pose's latency counts from: the capture time, or the receipt time when the
    stamp is a recorded one replayed as it is (a replay with ``timestamps: source``), which is
    not "now"."""
    return t_cap if 0 <= now - t_cap < max_age_ns else t_recv


class Mailbox:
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


class Pipeline:
    """Frames from the camera through the model to raw ``"cnn"`` poses (not published here).

    Args:
        camera: the camera (opened by the runtime).
        model: the loaded model.
        clock: the host clock every stamp is on.
        fusion_cfg: ``runtime.fusion`` (the CNN pose's covariance).
        state: the run's shared counters and lock.
        cam_offset: the camera's planar pose in the base frame when the model gives camera
            poses (they are moved back to ``base_link``), else ``None``.
        grab_timeout_s: how long one wait for a frame lasts.
    """

    def __init__(self, camera: Camera, model: RuntimeModel, clock: Clock,
                 fusion_cfg: FusionConfig, state: RunState, cam_offset: Pose2D | None,
                 grab_timeout_s: float) -> None:
        self.camera, self.model, self.clock = camera, model, clock
        self.fusion_cfg = fusion_cfg
        self.state = state
        self.cam_offset = cam_offset
        self.grab_timeout_s = grab_timeout_s
        self.max_plausible_age_ns = MAX_PLAUSIBLE_AGE_NS
        self.cnn_counts: Counter[str] = Counter()  # CNN outputs refused before the fusion
        self._last_seq = -1
        # just-in-time preprocessing (perf_counter seconds): when the model call in progress
        # started, and running means of the model call and of preprocessing
        self._infer_start: float | None = None
        self._ema_infer_s = 0.0
        self._ema_pre_s = 0.0
        self._infer_done = threading.Event()
        self.buffers: list[np.ndarray] = []
        self._free: list[np.ndarray] = []

    # -- frames --------------------------------------------------------------------------
    def take(self, timeout_s: float) -> tuple[Frame, int] | None:
        """The next newer frame and its receipt time; counts the frames skipped before it."""
        frame = self.camera.latest(timeout_s, newer_than=self._last_seq)
        if frame is None:
            return None
        t_recv = self.clock.now_ns()
        s = self.state.summary
        if self._last_seq >= 0 and frame.seq > self._last_seq + 1:
            with self.state.lock:
                s.dropped_stale += frame.seq - self._last_seq - 1
        self._last_seq = frame.seq
        s.frames_seen += 1
        return frame, t_recv

    def camera_finished(self) -> bool:
        """A finite source (a replayed session or video) delivered its last frame."""
        return bool(getattr(self.camera, "finished", False))

    def capture_time(self, frame: Frame, t_recv: int) -> int:
        """The frame's capture time on the runtime's clock (receipt time for another clock)."""
        return frame.t_ns if frame.clock == self.clock.name else t_recv

    def check_camera(self, frame: Frame) -> None:
        """Refuse a camera the model was not made for (frame size, eye)."""
        h, w = frame.image.shape[:2]
        self.model.facts.check_frame(w, h)
        eye, want = frame.meta.get("eye"), self.model.facts.camera.get("eye")
        if eye and want and eye != want:
            raise ModelError(f"the model was trained on the {want} eye but the camera gives the "
                             f"{eye} eye: set camera.params.eye: {want}")

    def prepare(self, frame: Frame, localizer: Localizer | None) -> bool:
        """Refuse a camera the map was not made for and allocate the input buffers; True when
        the fast preprocessing agrees with the reference one."""
        h, w = frame.image.shape[:2]
        size = None if localizer is None else tuple(localizer.image_size)
        if size is not None and size != (0, 0) and size != (w, h):
            raise ModelError(f"the map was built from {size[0]}x{size[1]} frames but the camera "
                             f"gives {w}x{h}: configure the camera like the mapping session")
        fast = self.model.check_preprocessing(frame.image)
        log.info("model %s (%s), input %dx%d from %dx%d frames, %s preprocessing",
                 self.model.path, self.model.backend.describe(), self.model.facts.input_width,
                 self.model.facts.input_height, w, h, "fast" if fast else "reference")
        # three buffers: one each for the grab thread and the model, one in the mailbox
        self.buffers = [self.model.preprocessor.new_buffer() for _ in range(3)]
        self._free = list(self.buffers)
        return fast

    # -- the first frame and the sequential loop -----------------------------------------
    def first(self, frame: Frame, t_recv: int) -> tuple[np.ndarray, float]:
        """Preprocess the first frame; returns the input and its preprocessing seconds."""
        t_pre = time.perf_counter()
        x0 = self.model.preprocess(frame.image, self.buffers[0])
        return x0, time.perf_counter() - t_pre

    def seed_timing(self, pre_s: float, infer_s: float) -> None:
        """The first frame's times start the running means."""
        self._ema_pre_s, self._ema_infer_s = pre_s, infer_s

    def take_prepared(self) -> Item | None:
        """The sequential path: the next frame, preprocessed into the first buffer."""
        got = self.take(self.grab_timeout_s)
        if got is None:
            return None
        return got[0], got[1], self.model.preprocess(got[0].image, self.buffers[0])

    # -- CNN -----------------------------------------------------------------------------
    def infer(self, frame: Frame, t_recv: int, buf: np.ndarray, *, overlap: bool
              ) -> PoseEstimate | None:
        """Run the model on one prepared input (timed for the grab thread); with ``overlap``
        the buffer goes back to the grab thread afterwards."""
        lock = self.state.lock
        t_inf = time.perf_counter()
        with lock:
            self._infer_start = t_inf
            self._infer_done.clear()
        pose = self.process(frame, t_recv, buf)
        with lock:
            dt = time.perf_counter() - t_inf
            self._ema_infer_s += 0.1 * (dt - self._ema_infer_s)
            self._infer_start = None
            self._infer_done.set()
        if overlap:
            with lock:
                self._free.append(buf)
        return pose

    def process(self, frame: Frame, t_recv: int, buf: np.ndarray) -> PoseEstimate | None:
        """The CNN pose of one frame; ``None`` (counted) when the model's output is not a
        finite pose."""
        c0 = time.perf_counter()
        out = self.model.backend.infer(buf)
        try:
            x, y, yaw = self.model.decode(out)
        except ModelError as err:  # decode's gate (OutputRejected: non_finite, absurd_position)
            reason = str(getattr(err, "reason", "non_finite"))
            self.cnn_counts[reason] += 1
            n = self.cnn_counts[reason]
            if n in (1, 10, 100) or n % 1000 == 0:
                log.warning("frame %d: %s (%d so far): not published", frame.seq, err, n,
                            extra=event("cnn_rejected", reason=reason, count=n, seq=frame.seq))
            return None
        compute_ns = int((time.perf_counter() - c0) * 1e9)
        if self.cam_offset is not None:
            b = camera_to_base_2d(Pose2D(x, y, yaw), self.cam_offset)
            x, y, yaw = b.x, b.y, b.yaw
        now = self.clock.now_ns()
        t0 = self.capture_time(frame, t_recv)
        t_lat = latency_start(now, t0, t_recv, self.max_plausible_age_ns)
        f = self.fusion_cfg
        cov = (f.cnn_sigma_xy_m ** 2, 0.0, 0.0, 0.0, f.cnn_sigma_xy_m ** 2, 0.0,
               0.0, 0.0, f.cnn_sigma_yaw_rad ** 2)
        return PoseEstimate(t0, self.clock.name, x, y, yaw, cov, max(0, now - t_lat), "cnn",
                            frame.seq, "cnn", compute_ns)

    # -- grab thread ---------------------------------------------------------------------
    def grab_loop(self, mailbox: Mailbox) -> None:
        """Prepare the next input just in time: when the model is about to finish the current
        frame, take the newest camera frame and preprocess it, so it is both as fresh as a
        sequential loop would take it and ready the moment the model is free. A frame is
        preprocessed once per model call, not once per camera frame."""
        lock, stop = self.state.lock, self.state.stop_event
        try:
            while not stop.is_set():
                if not mailbox.wait_empty(self.grab_timeout_s):
                    continue
                with lock:
                    start, infer_s, pre_s = self._infer_start, self._ema_infer_s, self._ema_pre_s
                if start is not None:
                    wake = start + infer_s - pre_s - 0.0005
                    delay = wake - time.perf_counter()
                    if delay > 0:
                        self._infer_done.wait(min(delay, self.grab_timeout_s))
                        continue  # re-check: the model may have finished early
                got = self.take(self.grab_timeout_s)
                if got is None:
                    if self.camera_finished():
                        return  # the mailbox closes: the main loop ends after the last frame
                    continue
                frame, t_recv = got
                with lock:
                    buf = self._free.pop()
                t0 = time.perf_counter()
                self.model.preprocess(frame.image, buf)
                dt = time.perf_counter() - t0
                with lock:
                    self._ema_pre_s += 0.1 * (dt - self._ema_pre_s)
                old = mailbox.put((frame, t_recv, buf))
                if old is not None:
                    with lock:
                        self.state.summary.dropped_stale += 1
                        self._free.append(old[2])
        except BaseException as err:
            self.state.fail(err)
        finally:
            mailbox.close()
