"""Shared pieces for the views tests: a small real map of the simulated lab with its frames
replayed on a virtual clock (as tests/infer/test_runtime_maplocalizer.py), a base whose
samples carry the truth, and decoders of what the views write (protobuf by the schema the
writer gives, JSON)."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.infer.conftest import NumberedCamera, ValueBackend, value_facts
from tests.infer.test_runtime_maplocalizer import (  # noqa: F401 - lab_map: a fixture
    FPS,
    BiasedTruthCNN,
    TruthBase,
    lab_map,
)
from tests.views.mcap_io import decode, read_back  # noqa: F401 - for the tests here
from youbotloc.clock import VirtualClock
from youbotloc.config import loads_config
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.notify import Notifier
from youbotloc.infer.observer import RunObserver
from youbotloc.infer.runtime import Runtime
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.types import BaseSample, Pose2D

#: without foxglove-sdk (the viewer extra) only the tests that need no SDK run
collect_ignore = ([] if importlib.util.find_spec("foxglove") is not None else
                  ["test_writer_live.py", "test_writer_mcap.py"])


class TruthSampleBase(TruthBase):
    """:class:`TruthBase` whose samples also carry the truth (as the simulated base does)."""

    def read(self) -> BaseSample:
        s = super().read()
        x, y, yaw = self.pose_at(s.odometry.t_ns)
        return BaseSample(s.wheels, s.odometry, Pose2D(float(x), float(y), float(yaw)),
                          s.odometry.t_ns, self.clock.name)


@dataclass
class Rig:
    """A run of the runtime with the real map localizer, fusion and the truth."""

    images: list[np.ndarray]
    truth: np.ndarray
    map_path: Path
    sha: str

    def run(self, views: RunObserver, *, seconds: float | None = None,
            before: Callable[[MapLocalizer], None] | None = None) -> Any:
        h, w = self.images[0].shape[:2]
        clock = VirtualClock(1_000_000_000_000)
        cam = NumberedCamera(clock, FPS, images=self.images)
        base = TruthSampleBase(clock, cam, self.truth)
        cfg = loads_config(
            "runtime:\n  pose_guard: {mode: off}\n  fusion: {odom_rate_hz: 20}\n"
            "  status_interval_s: 0.5\n"
            f"  localizer: {{enabled: true, map: {self.map_path}, map_sha256: {self.sha}}}\n",
            "test.yaml")
        facts = value_facts(camera={"mode": "sim", "eye": "left", "width": w, "height": h})
        inputs = [RuntimeModel(ValueBackend(), facts).preprocess(img) for img in self.images]
        model = RuntimeModel(BiasedTruthCNN(inputs, self.truth), facts)
        loc = MapLocalizer.open(self.map_path, expect_sha256=self.sha)
        try:
            if before is not None:
                before(loc)
            rt = Runtime(cfg, clock, model, cam, [], base=base, fusion=True, localizer=loc,
                         notifier=Notifier({}), views=views, map_geometry=loc.geometry())
            return rt.run(seconds=seconds if seconds is not None
                          else (len(self.images) - 1) / FPS)
        finally:
            loc.close()


@pytest.fixture
def rig(lab_map: tuple[Any, Any, Path, str]) -> Rig:  # noqa: F811 - the fixture
    images, truth, path, sha = lab_map
    return Rig(list(images), truth, path, sha)
