"""Shared pytest configuration."""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from youbotloc.config.train import TrainConfig

REQUIRE_TOOLS = os.environ.get("YOUBOTLOC_REQUIRE_TOOLS") == "1"

# Safety net: whatever test starts a DDS participant (directly, in a subprocess, or through
# doctor), discovery stays on this machine and in a domain of this run's own.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 200))


def require_tool(name: str) -> str:
    """Path of an external tool; skip the test without it (fail in CI, where it must exist)."""
    path = shutil.which(name)
    if path is None:
        if REQUIRE_TOOLS:
            pytest.fail(f"{name} is required here (YOUBOTLOC_REQUIRE_TOOLS=1) but not installed")
        pytest.skip(f"{name} not installed")
    return path


# -- a tiny dataset and a quickly trained model, shared by the model and evaluate tests --------

@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """400 smooth pose-coded frames of 64x48, shuttle route at 1 m/s (about 7 laps over the
    12 m room), 8 s time blocks."""
    from tests.fakes.pose_images import write_dataset
    root = tmp_path_factory.mktemp("ds") / "tiny"
    return write_dataset(root, n=400, width=64, height=48, fps=5.0, speed=1.0,
                         pattern="train:24s,skip:1s,select:6s,skip:1s,test:8s,skip:1s",
                         kind="smooth")


def tiny_config(**kw: Any) -> TrainConfig:
    base = TrainConfig(architecture="cnn_bn", input_width=48, input_height=36, batch_size=16,
                       epochs=2, patience=3, learning_rate=3e-3)
    return dataclasses.replace(base, **kw)


@pytest.fixture(scope="session")
def tiny_model(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cnn_bn model trained for 2 epochs on the tiny dataset (quality irrelevant), once for
    the whole run; its frame cache goes to a temporary folder, never the user's."""
    torch = pytest.importorskip("torch")
    from youbotloc.model.train import train
    torch.set_num_threads(2)
    out = tmp_path_factory.mktemp("model") / "tiny.pt"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("YOUBOTLOC_CACHE", str(tmp_path_factory.mktemp("tiny_model_cache")))
        train(tiny_dataset, out, tiny_config(), progress=False)
    return out
