"""The simulated ZED (``camera.plugin: sim``)."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from youbotloc.clock import participation, s_to_ns
from youbotloc.errors import ConfigError, DeviceIOError
from youbotloc.interfaces import Camera, CameraStats
from youbotloc.registry import DeviceContext
from youbotloc.sim.render import ZED_BASELINE_M, ZED_HFOV_DEG, Imager, Intrinsics, Renderer
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.types import Frame

log = logging.getLogger(__name__)

#: the ZED's largest side-by-side mode (2K: two 2208 x 1242 eyes); nothing larger is rendered
MAX_SIDE_BY_SIDE = (4416, 1242)


class SimCamera(Camera):
    """The simulated ZED: renders the world from the camera's true pose on a capture thread.

    Frames come at ``fps`` with Gaussian jitter (``sim.frame_jitter_ms``), optionally dropped
    (``sim.frame_drop_prob``), stamped at capture on the host clock. ``Frame.image`` is the
    configured eye; with ``stereo: true`` the right eye comes in ``Frame.right``.
    """

    @dataclass(frozen=True)
    class Config:
        """``camera.params`` of the ``sim`` plugin."""

        fps: float = field(default=30.0, metadata={"gt": 0.0, "max": 100.0})
        #: the side-by-side image size of the ZED mode (VGA: 1344 x 376, two 672 x 376 eyes)
        resolution: tuple[int, int] = (1344, 376)
        #: render this much smaller directly (0.5: 336 x 188 per eye, the model's input)
        scale: float = field(default=1.0, metadata={"gt": 0.0, "max": 1.0})
        eye: Literal["left", "right"] = "left"
        #: also render the right eye into ``Frame.right`` (needs ``eye: left``)
        stereo: bool = False
        hfov_deg: float = field(default=ZED_HFOV_DEG, metadata={"gt": 10.0, "max": 170.0})
        baseline_m: float = field(default=ZED_BASELINE_M, metadata={"min": 0.0, "max": 1.0})

    def __init__(self, config: SimCamera.Config | None, ctx: DeviceContext) -> None:
        self.config = cfg = config or SimCamera.Config()
        if cfg.resolution[0] < 4 or cfg.resolution[1] < 2:
            raise ConfigError(f"camera.params.resolution: too small: {list(cfg.resolution)}")
        if cfg.resolution[0] > MAX_SIDE_BY_SIDE[0] or cfg.resolution[1] > MAX_SIDE_BY_SIDE[1]:
            raise ConfigError(f"camera.params.resolution: {list(cfg.resolution)} is larger than "
                              f"the ZED's largest mode {list(MAX_SIDE_BY_SIDE)} (side by side)")
        if cfg.stereo and cfg.eye != "left":
            raise ConfigError("camera.params.stereo: the right eye comes in Frame.right; "
                              "set eye: left with stereo: true")
        self.ctx = ctx
        self.clock = ctx.clock
        self.world: SimWorld = get_world(ctx)
        w = max(2, int(round(cfg.resolution[0] / 2 * cfg.scale)))
        h = max(2, int(round(cfg.resolution[1] * cfg.scale)))
        self.intrinsics = Intrinsics.from_hfov(w, h, cfg.hfov_deg)
        self._renderer = Renderer(self.world.scene, self.intrinsics)
        self._imager = Imager(w, h, self.world.sim.sensor_noise, self.world.sim.seed)
        self._buf = np.empty((h, w, 3), np.uint8)
        self._render_lock = threading.Lock()
        self._rng = self.world.rng("camera.timing")
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._next_ns: int | None = None
        self._stats = CameraStats()
        self._returned_seq = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._seq = 0

    # -- rendering (also used directly by tests and the bench) -------------------------------
    def render_at(self, t_ns: int, key: int = 0) -> tuple[np.ndarray, np.ndarray | None, float]:
        """The configured eye (and the right eye when stereo) as captured at host time ``t_ns``,
        with exposure and noise; ``key`` picks the noise. Returns ``(image, right, gain)``."""
        cfg = self.config
        gain = self.world.exposure(t_ns)
        offset = cfg.baseline_m if cfg.eye == "right" else 0.0
        with self._render_lock:  # the renderer's buffers are reused
            img = self._renderer.render(self.world.camera_pose(t_ns, offset), out=self._buf)
            image = self._imager.apply(img, gain, 2 * key)
            right = None
            if cfg.stereo:
                img = self._renderer.render(self.world.camera_pose(t_ns, cfg.baseline_m),
                                            out=self._buf)
                right = self._imager.apply(img, gain, 2 * key + 1)
        return image, right, gain

    # -- capture thread ----------------------------------------------------------------------
    def open(self) -> None:
        """Start capturing."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._error = None
        with self._cond:
            self._frame = None  # a reopened camera does not hand out a frame from before
        self._t_open = self.clock.now_ns()
        self._started.clear()
        self._thread = threading.Thread(target=self._run, name="sim-camera", daemon=True)
        self._thread.start()
        # in virtual time the thread must take part before the caller's next sleep, or the
        # clock could jump past the first frames
        self._started.wait(5.0)

    def _run(self) -> None:
        clock = self.clock
        try:
            with participation(clock):
                self._started.set()
                self._capture_loop()
        except BaseException as err:  # reported through latest()
            log.exception("sim camera thread failed")
            self._error = err
        finally:
            self._started.set()
            with self._cond:
                self._next_ns = None
                self._cond.notify_all()

    def _capture_loop(self) -> None:
        sim = self.world.sim
        period = s_to_ns(1.0 / self.config.fps)
        jitter_ns = s_to_ns(sim.frame_jitter_ms / 1000.0)
        slot = 0
        dropped_since = 0
        while not self._stop.is_set():
            slot += 1
            nominal = self._t_open + slot * period
            j = int(self._rng.normal(0.0, jitter_ns)) if jitter_ns else 0
            j = max(-period // 3, min(period // 3, j))
            t_cap = nominal + j
            with self._cond:
                self._next_ns = t_cap
                self._cond.notify_all()
            if self._stop.is_set():
                break
            self.clock.sleep_until_ns(t_cap)
            if self._stop.is_set():
                break
            now = self.clock.now_ns()
            late = (now - t_cap) // period
            if late >= 1:  # the capture thread fell behind: those frames are lost
                slot += int(late)
                dropped_since += int(late)
                self._stats.dropped += int(late)
                t_cap = now
            if sim.frame_drop_prob and self._rng.random() < sim.frame_drop_prob:
                dropped_since += 1
                self._stats.dropped += 1
                continue
            image, right, gain = self.render_at(t_cap, key=slot)
            pose = self.world.base_pose(t_cap)
            frame = Frame(t_ns=t_cap, clock=self.clock.name, seq=self._seq, image=image,
                          stamp_source="sim", right=right, dropped_before=dropped_since,
                          meta={"exposure": gain, "eye": self.config.eye,
                                "sim_base_pose": (pose.x, pose.y, pose.yaw)})
            dropped_since = 0
            with self._cond:
                self._frame = frame
                self._seq += 1
                self._stats.new += 1
                self._next_ns = None
                self._cond.notify_all()

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """The newest frame with ``seq > newer_than``, waiting up to ``timeout_s`` on the
        host clock (virtual or real) for one; ``None`` on timeout.

        Raises:
            DeviceIOError: the camera is not open or its capture thread failed.
        """
        clock = self.clock
        deadline = clock.now_ns() + s_to_ns(timeout_s)
        with self._cond:
            while True:
                f = self._frame
                if f is not None and f.seq > newer_than:
                    if f.seq <= self._returned_seq:
                        self._stats.duplicate += 1
                    self._returned_seq = max(self._returned_seq, f.seq)
                    self._stats.last_age_ns = clock.now_ns() - f.t_ns
                    return f
                if self._error is not None:
                    raise DeviceIOError(f"sim camera failed: {self._error}") from self._error
                if self._thread is None or not self._thread.is_alive():
                    raise DeviceIOError("sim camera is not open")
                now = clock.now_ns()
                if now >= deadline:
                    return None
                nxt = self._next_ns
                if nxt is None or now >= nxt:
                    # the capture thread is rendering: no clock time passes meanwhile
                    self._cond.wait(0.05)
                    continue
                self._cond.release()
                try:
                    clock.sleep_until_ns(min(deadline, nxt))
                finally:
                    self._cond.acquire()

    @property
    def stats(self) -> CameraStats:
        return self._stats

    def close(self) -> None:
        """Stop the capture thread (in virtual time this lets the clock reach the pending
        capture time, at most one frame period)."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        while thread.is_alive():
            with self._cond:
                nxt = self._next_ns
            if self.clock.is_virtual and nxt is not None and self.clock.now_ns() < nxt:
                self.clock.sleep_until_ns(nxt)
            thread.join(timeout=0.05)
        self._thread = None

    def describe(self) -> dict[str, Any]:
        i = self.intrinsics
        return {"plugin": "SimCamera", "fps": self.config.fps, "width": i.width,
                "height": i.height, "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy,
                "eye": self.config.eye, "stereo": self.config.stereo}
