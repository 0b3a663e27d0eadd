"""Fixtures for the model tests: a tiny ray-cast dataset and a quickly trained model."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

torch = pytest.importorskip("torch")

from tests.fakes.pose_images import write_dataset  # noqa: E402
from youbotloc.config.train import TrainConfig  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _small_torch() -> None:
    torch.set_num_threads(2)


@pytest.fixture(scope="package", autouse=True)
def _own_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Frame caches and rescued checkpoints (youbotloc.files.cache_dir: $YOUBOTLOC_CACHE) go
    to a temporary folder while the model tests run, never the user's; undone after them, so
    other packages' tests are not moved."""
    path = tmp_path_factory.mktemp("model_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("YOUBOTLOC_CACHE", str(path))
        yield path


@pytest.fixture(scope="package")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """400 smooth pose-coded frames of 64x48, shuttle route at 1 m/s (about 7 laps over the
    12 m room), 8 s time blocks."""
    root = tmp_path_factory.mktemp("ds") / "tiny"
    return write_dataset(root, n=400, width=64, height=48, fps=5.0, speed=1.0,
                         pattern="train:24s,skip:1s,select:6s,skip:1s,test:8s,skip:1s",
                         kind="smooth")


def tiny_config(**kw: Any) -> TrainConfig:
    base = TrainConfig(architecture="cnn_bn", input_width=48, input_height=36, batch_size=16,
                       epochs=2, patience=3, learning_rate=3e-3)
    return dataclasses.replace(base, **kw)


@pytest.fixture(scope="package")
def tiny_model(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory,
               _own_cache: Path) -> Path:
    """A cnn_bn model trained for 2 epochs on the tiny dataset (quality irrelevant)."""
    from youbotloc.model.train import train
    out = tmp_path_factory.mktemp("model") / "tiny.pt"
    train(tiny_dataset, out, tiny_config(), progress=False)
    return out
