"""The ``runtime:`` section: ``youbotloc run`` (the live pose runtime)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal


@dataclass(frozen=True)
class FusionConfig:
    """Wheel-odometry fusion: an EKF on the ``map -> odom`` correction.

    The filter state is the offset between the odometry frame and the map; odometry moves the
    robot inside ``odom`` and grows the offset's uncertainty with distance travelled, CNN fixes
    (at their capture time) correct it. Output comes at ``odom_rate_hz``.
    """

    enabled: bool = True
    #: Mahalanobis gate on CNN fixes (chi-square, 3 dof); fixes beyond it are rejected.
    gate_chi2: float = field(default=16.0, metadata={"gt": 0.0})
    cnn_sigma_xy_m: float = field(default=0.10, metadata={"gt": 0.0})
    cnn_sigma_yaw_rad: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_per_m: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_yaw_per_rad: float = field(default=0.05, metadata={"gt": 0.0})
    #: how often the base is read and a fused pose published.
    odom_rate_hz: float = field(default=50.0, metadata={"gt": 0.0, "max": 1000.0})
    #: after this many rejected fixes in a row the filter restarts from the next fix
    #: (the robot was lifted or the odometry jumped).
    reinit_after_rejects: int = field(default=10, metadata={"min": 1})
    #: odometry history kept to place delayed fixes at their capture time.
    history_s: float = field(default=2.0, metadata={"gt": 0.0, "max": 60.0})


@dataclass(frozen=True)
class PoseGuardConfig:
    """Is the camera still where the model was trained from? ``refuse``: do not start (and
    withhold poses while the arm is away), ``warn``: log only, ``off``. YAML reads a bare
    ``off`` as false, which is taken to mean ``off``."""

    mode: Literal["refuse", "warn", "off"] | bool = "refuse"
    tolerance_rad: float = field(default=0.05, metadata={"gt": 0.0, "max": 1.0})
    check_interval_s: float = field(default=1.0, metadata={"gt": 0.0})

    def __post_init__(self) -> None:
        if self.mode is False:
            object.__setattr__(self, "mode", "off")
        elif self.mode not in ("refuse", "warn", "off"):
            raise ValueError(f"mode: expected 'refuse', 'warn' or 'off', got {self.mode!r}")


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
    #: preprocess the next frame on a second thread while the model runs on this one.
    overlap: bool = True
    #: no new frame for this long: the loop stops pinging the systemd watchdog (restart).
    stall_timeout_s: float = field(default=10.0, metadata={"gt": 0.0})
    #: onnxruntime / torch intra-op threads (0: the library's default).
    threads: int = field(default=0, metadata={"min": 0, "max": 256})
