"""The simulated ZED (``camera.plugin: sim``): a :class:`ThreadedCamera` whose capture hook
renders the world."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from youbotloc.clock import s_to_ns
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.errors import ConfigError
from youbotloc.registry import DeviceContext
from youbotloc.sim import doctor as sim_doctor
from youbotloc.sim.render import ZED_BASELINE_M, ZED_HFOV_DEG, Imager, Intrinsics, Renderer
from youbotloc.sim.world import SimWorld, get_world

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)

#: the ZED's largest side-by-side mode (2K: two 2208 x 1242 eyes); nothing larger is rendered
MAX_SIDE_BY_SIDE = (4416, 1242)


class SimCamera(ThreadedCamera):
    """The simulated ZED: renders the world from the camera's true pose.

    The capture thread, the newest-frame slot, the counters and virtual time are
    :class:`ThreadedCamera`'s; this class only makes frames (:meth:`_capture`). Frames come at
    ``fps`` with Gaussian jitter (``sim.frame_jitter_ms``), optionally dropped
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

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return sim_doctor.sim_checks(kind, spec, cfg)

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
        super().__init__(ctx)
        self.world: SimWorld = get_world(ctx)
        w = max(2, int(round(cfg.resolution[0] / 2 * cfg.scale)))
        h = max(2, int(round(cfg.resolution[1] * cfg.scale)))
        self.intrinsics = Intrinsics.from_hfov(w, h, cfg.hfov_deg)
        self._renderer = Renderer(self.world.scene, self.intrinsics)
        self._imager = Imager(w, h, self.world.sim.sensor_noise, self.world.sim.seed)
        self._buf = np.empty((h, w, 3), np.uint8)
        self._render_lock = threading.Lock()
        self._rng = self.world.rng("camera.timing")
        self._period_ns = s_to_ns(1.0 / cfg.fps)
        self._jitter_ns = s_to_ns(self.world.sim.frame_jitter_ms / 1000.0)
        self._t_open = 0
        self._slot = 0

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

    # -- the capture hooks -----------------------------------------------------------------
    def _connect(self) -> None:
        """Nothing to open: the frame times count from now."""
        self._t_open = self.clock.now_ns()
        self._slot = 0

    def _disconnect(self) -> None:
        """Nothing to release."""

    def _capture(self) -> Captured | None:
        """The next frame: at its slot time plus jitter, unless dropped (then the next)."""
        sim = self.world.sim
        period = self._period_ns
        dropped = 0
        while True:
            self._slot += 1
            j = int(self._rng.normal(0.0, self._jitter_ns)) if self._jitter_ns else 0
            j = max(-period // 3, min(period // 3, j))
            t_cap = self._t_open + self._slot * period + j
            if self._pace_until(t_cap):
                return None
            now = self.clock.now_ns()
            late = (now - t_cap) // period
            if late >= 1:  # the capture thread fell behind: those frames are lost
                self._slot += int(late)
                dropped += int(late)
                t_cap = now
            if sim.frame_drop_prob and self._rng.random() < sim.frame_drop_prob:
                dropped += 1
                continue
            image, right, gain = self.render_at(t_cap, key=self._slot)
            pose = self.world.base_pose(t_cap)
            return Captured(image=image, t_ns=t_cap, stamp_source="sim", right=right,
                            dropped_before=dropped,
                            meta={"exposure": gain, "eye": self.config.eye,
                                  "sim_base_pose": (pose.x, pose.y, pose.yaw)})

    def describe(self) -> dict[str, Any]:
        i = self.intrinsics
        return {"plugin": "SimCamera", "fps": self.config.fps, "width": i.width,
                "height": i.height, "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy,
                "eye": self.config.eye, "stereo": self.config.stereo,
                **({"baseline_m": self.config.baseline_m} if self.config.stereo else {})}
