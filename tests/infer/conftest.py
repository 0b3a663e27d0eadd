"""Shared pieces for the runtime tests: a camera that produces numbered frames on its own
thread on the injected clock (a ThreadedCamera), a base and an arm that answer from scripts,
and a backend whose output is a known function of the image (so each pose can be traced back
to its frame)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from youbotloc.clock import Clock, MonotonicClock, s_to_ns
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.infer.backends import Backend, RuntimeModel
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.model.io import ModelMeta
from youbotloc.registry import DeviceContext
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

W, H = 64, 36  # camera frames
IW, IH = 32, 18  # model input


def frame_value(seq: int) -> int:
    return 20 + seq % 200


class NumberedCamera(ThreadedCamera):
    """Frames at ``fps`` on the injected clock, every pixel = :func:`frame_value` (seq).

    Built on :class:`~youbotloc.drivers.camera.base.ThreadedCamera` (its capture thread,
    newest-frame slot and statistics), implementing only its hooks. Frame ``k`` is captured
    at ``t0 + phase_ns + k / fps`` (``t0``: the clock at ``open()``); the default phase (1 ms)
    keeps captures off the 2 ms grid a virtual-time consumer polls on, so on a
    :class:`~youbotloc.clock.VirtualClock` every frame is taken exactly 1 ms after its capture
    by a consumer that is waiting for it.

    Args:
        clock: the clock frames are made and stamped on.
        fps: frame rate.
        size: (width, height).
        stop_after: after this many frames the camera goes quiet (no frame, no end).
        stamp: ``(seq, t_capture) -> Frame.t_ns`` (default: the capture time).
        meta: every frame's ``meta``.
        stamp_source: every frame's ``stamp_source``.
        images: the frames' images (instead of numbered ones); the camera goes quiet after
            the last.
    """

    def __init__(self, clock: Clock, fps: float = 50.0, size: tuple[int, int] = (W, H),
                 stop_after: int | None = None, *, phase_ns: int = 1_000_000,
                 stamp: Callable[[int, int], int] | None = None,
                 meta: dict[str, Any] | None = None, stamp_source: str = "sim",
                 images: Sequence[np.ndarray] | None = None) -> None:
        super().__init__(DeviceContext(clock=clock))
        if images is not None:
            size = (images[0].shape[1], images[0].shape[0])
            stop_after = len(images) if stop_after is None else min(stop_after, len(images))
        self.fps, self.size, self.stop_after, self.phase_ns = fps, size, stop_after, phase_ns
        self.stamp, self.stamp_source, self.images = stamp, stamp_source, images
        self.meta = {"eye": "left"} if meta is None else meta
        self.t0 = 0
        self.n = 0  # frames made
        self.opened = self.closed = 0

    def t_of(self, seq: int) -> int:
        """When frame ``seq`` is captured."""
        return self.t0 + self.phase_ns + round(seq * 1e9 / self.fps)

    def _connect(self) -> None:
        self.opened += 1
        self.t0, self.n = self.clock.now_ns(), 0

    def _capture(self) -> Captured | None:
        if self.stop_after is not None and self.n >= self.stop_after:
            t = self.t_of(self.n)
            while not self._sleep_until(t):  # quiet: no frame, no end of input
                t += round(1e9 / self.fps)
            return None
        t = self.t_of(self.n)
        if self._sleep_until(t):
            return None
        img = (self.images[self.n] if self.images is not None else
               np.full((self.size[1], self.size[0], 3), frame_value(self.n), np.uint8))
        t_ns = self.stamp(self.n, t) if self.stamp is not None else t
        self.n += 1
        return Captured(img, t_ns, self.stamp_source, meta=dict(self.meta))

    def _disconnect(self) -> None:
        self.closed += 1


class ValueBackend(Backend):
    """Output (cm, cm, deg) = (100 * mean pixel, -100 * mean pixel, 0): with the identity
    normalisation below, x_m is the frame's pixel value / 255."""

    name = "value"

    def __init__(self, delay_s: float = 0.0, clock: Clock | None = None) -> None:
        self.delay_s, self.clock = delay_s, clock
        self.calls = 0

    def infer(self, x: np.ndarray) -> np.ndarray:
        """``delay_s`` of compute: slept on ``clock`` (virtual time moves by exactly that
        much), or in real time without a clock."""
        self.calls += 1
        if self.delay_s and self.clock is not None:
            self.clock.sleep_ns(s_to_ns(self.delay_s))
        elif self.delay_s:
            time.sleep(self.delay_s)
        m = float(x.mean())
        return np.array([[100.0 * m, -100.0 * m, 10.0]], np.float32)


def value_facts(arm_pose: tuple[float, ...] | None = None, camera: dict[str, Any] | None = None,
                label_frame: str = "base", camera_in_base: tuple[float, ...] | None = None
                ) -> ModelMeta:
    """Metadata of the value model; its outputs are base poses unless ``label_frame="camera"``."""
    return ModelMeta(architecture="value", input_width=IW, input_height=IH,
                     mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0), yaw_encoding="degrees",
                     camera=camera if camera is not None else {"mode": "sim", "eye": "left",
                                                               "width": W, "height": H},
                     arm_viewing_pose=arm_pose, label_frame=label_frame,
                     camera_in_base=camera_in_base)


def value_model(delay_s: float = 0.0, clock: Clock | None = None, **kw: Any) -> RuntimeModel:
    return RuntimeModel(ValueBackend(delay_s, clock), value_facts(**kw), sha256="ab" * 32)


class LineBase(BaseDriver):
    """Odometry of a robot driving along +x at ``speed`` m/s from t0 (host monotonic)."""

    def __init__(self, speed: float = 0.5, clock: Clock | None = None) -> None:
        self.speed, self.clock = speed, clock or MonotonicClock()
        self.t0: int | None = None
        self.reads = 0

    def read(self) -> BaseSample:
        t = self.clock.now_ns()
        if self.t0 is None:
            self.t0 = t
        self.reads += 1
        x = self.speed * (t - self.t0) / 1e9
        w = WheelState(t, self.clock.name, (0, 0, 0, 0), (0.0,) * 4, (0.0,) * 4)
        return BaseSample(w, Odometry(t, self.clock.name, x, 0.0, 0.0, self.speed))


VIEWING = (2.9496, 0.65, -1.85, 3.25, 2.9234)


@dataclass
class ScriptArm(ArmDriver):
    """Joint angles ``q``; between ``away[0]`` and ``away[1]`` (ns on ``clock``) ``q_away``."""

    q: tuple[float, ...] = VIEWING
    clock: Clock = field(default_factory=MonotonicClock)
    away: tuple[int, int] | None = None
    q_away: tuple[float, ...] = VIEWING

    def read(self) -> JointState:
        t = self.clock.now_ns()
        q = self.q_away if self.away is not None and self.away[0] <= t < self.away[1] else self.q
        return JointState(t, self.clock.name, q)

    def command_positions(self, q: Any) -> None:
        self.q = tuple(q)


@pytest.fixture(autouse=True)
def _runtime_cache(tmp_path_factory: pytest.TempPathFactory,
                   monkeypatch: pytest.MonkeyPatch) -> None:
    """ONNX exports of test models go to a temporary cache, not the user's ~/.cache."""
    monkeypatch.setenv("YOUBOTLOC_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def make_model_file(path: Any, *, width: int = W, height: int = H, input_size: tuple[int, int]
                    = (64, 36), camera: dict[str, Any] | None = None,
                    arm_pose: tuple[float, ...] | None = None, seed: int = 0) -> Any:
    """A tiny thesis network saved as a real youbotloc model file (random weights)."""
    import torch

    from youbotloc.model.io import ModelMeta, save_model
    from youbotloc.model.nets import build
    torch.manual_seed(seed)
    params = {"filters": 4, "dense": [8, 8]}
    module = build("thesis", dict(params, outputs=3), input_size, pretrained=False)
    meta = ModelMeta(architecture="thesis", input_width=input_size[0],
                     input_height=input_size[1], arch_params=params,
                     camera=camera if camera is not None else
                     {"mode": "sim", "eye": "left", "width": width, "height": height},
                     arm_viewing_pose=arm_pose)
    return save_model(path, module, meta)


def seq_of(image: np.ndarray) -> int:
    """The frame number a :class:`NumberedCamera` image carries (seq < 200)."""
    return int(round(float(image.mean()))) - 20
