"""The ``runtime:`` section: ``youbotloc run``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal


@dataclass(frozen=True)
class FusionConfig:
    enabled: bool = True
    #: Mahalanobis gate on CNN fixes (chi-square, 3 dof); fixes beyond it are rejected.
    gate_chi2: float = field(default=16.0, metadata={"gt": 0.0})
    cnn_sigma_xy_m: float = field(default=0.10, metadata={"gt": 0.0})
    cnn_sigma_yaw_rad: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_per_m: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_yaw_per_rad: float = field(default=0.05, metadata={"gt": 0.0})


@dataclass(frozen=True)
class PoseGuardConfig:
    mode: Literal["refuse", "warn", "off"] = "refuse"
    tolerance_rad: float = field(default=0.05, metadata={"gt": 0.0, "max": 1.0})
    check_interval_s: float = field(default=1.0, metadata={"gt": 0.0})


@dataclass(frozen=True)
class RuntimeConfig:
    model: Path = Path("models/model.pt")
    backend: Literal["auto", "torch", "onnxruntime"] = "auto"
    device: Literal["auto", "cpu", "cuda"] = "auto"
    fp16: bool = True
    fusion: FusionConfig = field(default_factory=FusionConfig)
    pose_guard: PoseGuardConfig = field(default_factory=PoseGuardConfig)
    publish_raw: bool = True
    watchdog: bool = True
    status_interval_s: float = field(default=5.0, metadata={"gt": 0.0})
