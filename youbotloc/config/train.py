"""The ``train:`` section: model architecture and training settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class TrainConfig:
    architecture: str = "thesis"
    input_width: int = field(default=336, metadata={"min": 16, "max": 4096})
    input_height: int = field(default=188, metadata={"min": 16, "max": 4096})
    yaw_encoding: Literal["degrees", "cos_sin"] = "degrees"
    batch_size: int = field(default=8, metadata={"min": 1, "max": 4096})
    epochs: int = field(default=30, metadata={"min": 1, "max": 10000})
    learning_rate: float = field(default=1e-3, metadata={"gt": 0.0, "max": 1.0})
    patience: int = field(default=3, metadata={"min": 1, "max": 1000})
    split: Literal["time_block", "random"] = "time_block"
    augment: bool = False
    workers: int = field(default=0, metadata={"min": 0, "max": 64})
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
