"""The runtime with the real :class:`~youbotloc.localize.localizer.MapLocalizer`: a small
stereo map of the simulated lab, its frames replayed on a virtual clock, a CNN that is 0.15 m
off, odometry from the truth. The geometric fixes must land on the truth and pull the fused
output onto it; every path says what it is."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.infer.conftest import NumberedCamera, ValueBackend, value_facts
from youbotloc.clock import VirtualClock
from youbotloc.config import loads_config
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.notify import Notifier
from youbotloc.infer.runtime import Runtime
from youbotloc.interfaces import BaseDriver
from youbotloc.types import BaseSample, Odometry, PoseEstimate, WheelState

pytestmark = pytest.mark.timeout(300)

FPS = 4.0
BIAS_M = 0.15


@pytest.fixture(scope="module")
def lab_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Path, str]:
    import cv2

    from youbotloc.dataset.format import Dataset
    from youbotloc.localize.map import build_map
    from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset
    root = tmp_path_factory.mktemp("lab")
    make_sim_dataset(root / "ds", SimDataSpec(frames=24, period_s=0.25, scale=0.5))
    ds = Dataset.open(root / "ds")
    rows = np.arange(len(ds))  # one contiguous stretch: the map of the frames we replay
    info = build_map(ds, rows, root / "map.npz")
    lab = ds.labels
    images = [cv2.imread(str(ds.root / lab["image"][i]), cv2.IMREAD_COLOR) for i in rows]
    truth = np.stack([lab["x_m"], lab["y_m"], np.radians(lab["yaw_deg"])], axis=1)[rows]
    return images, truth, info.path, info.sha256


class TruthBase(BaseDriver):
    """Odometry = the truth interpolated between the frames' labels (odom = map frame)."""

    def __init__(self, clock: VirtualClock, cam: NumberedCamera, truth: np.ndarray) -> None:
        self.clock, self.cam, self.truth = clock, cam, truth

    def pose_at(self, t_ns: int) -> np.ndarray:
        f = (t_ns - self.cam.t_of(0)) * FPS / 1e9
        i = int(np.clip(np.floor(f), 0, len(self.truth) - 2))
        a = float(np.clip(f - i, 0.0, 1.0))
        p0, p1 = self.truth[i], self.truth[i + 1]
        dyaw = np.angle(np.exp(1j * (p1[2] - p0[2])))
        return np.array([p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]),
                         p0[2] + a * dyaw])

    def read(self) -> BaseSample:
        t = self.clock.now_ns()
        x, y, yaw = self.pose_at(t)
        w = WheelState(t, self.clock.name, (0,) * 4, (0.0,) * 4, (0.0,) * 4)
        return BaseSample(w, Odometry(t, self.clock.name, float(x), float(y), float(yaw)))


class BiasedTruthCNN(ValueBackend):
    """The truth of the frame whose input it is given, BIAS_M off in x (metres in cm,
    degrees); ``inputs``: each frame's preprocessed input, in order."""

    def __init__(self, inputs: list[np.ndarray], truth: np.ndarray) -> None:
        super().__init__()
        self.inputs, self.truth = inputs, truth

    def infer(self, x: np.ndarray) -> np.ndarray:
        seq = next(i for i, xi in enumerate(self.inputs) if np.array_equal(xi, x))
        t = self.truth[seq]
        return np.array([[(t[0] + BIAS_M) * 100.0, t[1] * 100.0, np.degrees(t[2])]],
                        np.float32)


def test_real_map_localizer_in_the_runtime(lab_map: tuple[Any, Any, Path, str]) -> None:
    from youbotloc.localize.localizer import MapLocalizer
    images, truth, path, sha = lab_map
    h, w = images[0].shape[:2]
    clock = VirtualClock(1_000_000_000_000)
    cam = NumberedCamera(clock, FPS, images=images)  # the map's own frames at FPS
    base = TruthBase(clock, cam, truth)
    cfg = loads_config("runtime:\n  pose_guard: {mode: off}\n  fusion: {odom_rate_hz: 20}\n"
                       f"  localizer: {{enabled: true, map: {path}, map_sha256: {sha}}}\n",
                       "test.yaml")
    facts = value_facts(camera={"mode": "sim", "eye": "left", "width": w, "height": h})
    inputs = [RuntimeModel(ValueBackend(), facts).preprocess(img) for img in images]
    model = RuntimeModel(BiasedTruthCNN(inputs, truth), facts)
    poses: list[PoseEstimate] = []
    loc = MapLocalizer.open(path, expect_sha256=sha)
    try:
        assert loc.label_frame == "base" and tuple(loc.image_size) == (w, h)
        rt = Runtime(cfg, clock, model, cam, [], base=base, fusion=True, localizer=loc,
                     notifier=Notifier({}), on_pose=poses.append)
        s = rt.run(seconds=(len(images) - 1) / FPS)
    finally:
        loc.close()
    geo = [p for p in poses if p.source == "geometric"]
    assert s.geometric_attempts >= 5
    assert s.geometric_attempts <= s.geometric + sum(s.geometric_rejected.values())
    assert len(geo) >= 3, s.geometric_rejected
    errs = []
    for p in geo:
        assert p.compute_ns > 0 and p.fix_source == "geometric"
        tx, ty, _ = truth[p.frame_seq]
        errs.append(np.hypot(p.x - tx, p.y - ty))
    # keyframes' own images land on their labels; frames between keyframes are a few cm off
    # at this small size (the localizer's accuracy, not the runtime's): never the CNN's 0.15 m
    assert float(np.median(errs)) < 0.01 and max(errs) < 0.1
    first = min(p.t_ns for p in geo)
    fused = [p for p in poses if p.source == "fused" and p.t_ns > first + 500_000_000]
    assert fused and s.geometric_fused >= 3
    err = [np.hypot(p.x - base.pose_at(p.t_ns)[0], p.y - base.pose_at(p.t_ns)[1])
           for p in fused]
    cnn_err = BIAS_M
    assert float(np.mean(err)) < cnn_err / 3  # the geometry, not the biased CNN, decides


def test_old_runtime_localizer_keys_warn_and_yield_to_the_localizer_section(
        tmp_path: Path, caplog: pytest.LogCaptureFixture,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """runtime.localizer.threads/cov_scale stacked on the localizer's: now deprecated, the
    localizer section (and the map's calibrated cov_scale) is the one home."""
    import logging

    from youbotloc.config import loads_config
    from youbotloc.infer import runtime
    from youbotloc.localize.localizer import MapLocalizer
    seen: dict[str, Any] = {}

    def fake_open(cls: type, path: object, **kw: object) -> object:
        seen.update(kw)
        return object()

    monkeypatch.setattr(MapLocalizer, "open", classmethod(fake_open))
    cfg = loads_config("runtime:\n  localizer:\n    enabled: true\n    map: m.npz\n"
                       "    threads: 1\n    cov_scale: 2.0\n")
    with caplog.at_level(logging.WARNING):
        runtime.open_localizer(cfg)
    assert "runtime.localizer.threads is deprecated" in caplog.text
    assert "runtime.localizer.cov_scale is deprecated" in caplog.text
    assert seen["config"].threads == 1  # applied where localizer.threads is unset
    cfg = loads_config("runtime:\n  localizer:\n    enabled: true\n    map: m.npz\n"
                       "    threads: 1\nlocalizer:\n  threads: 2\n")
    runtime.open_localizer(cfg)
    assert seen["config"].threads == 2  # the localizer's own wins
