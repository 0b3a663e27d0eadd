"""Fixtures for the model tests: a tiny ray-cast dataset and a quickly trained model."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from tests.fakes.pose_images import write_dataset  # noqa: E402
from youbotloc.config.train import TrainConfig  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _small_torch(tmp_path_factory: pytest.TempPathFactory) -> None:
    torch.set_num_threads(2)
    os.environ["YOUBOTLOC_CACHE"] = str(tmp_path_factory.mktemp("frame_cache"))


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """400 smooth pose-coded frames of 64x48, shuttle route at 1 m/s (about 7 laps over the
    12 m room), 8 s time blocks."""
    root = tmp_path_factory.mktemp("ds") / "tiny"
    return write_dataset(root, n=400, width=64, height=48, fps=5.0, speed=1.0,
                         pattern="train:24s,skip:1s,select:6s,skip:1s,test:8s,skip:1s",
                         kind="smooth")


def tiny_config(**kw: object) -> TrainConfig:
    base = dict(architecture="cnn_bn", input_width=48, input_height=36, batch_size=16,
                epochs=2, patience=3, learning_rate=3e-3)
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def tiny_model(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cnn_bn model trained for 2 epochs on the tiny dataset (quality irrelevant)."""
    from youbotloc.model.train import train
    out = tmp_path_factory.mktemp("model") / "tiny.pt"
    train(tiny_dataset, out, tiny_config(), progress=False)
    return out
