"""The ``recorder:`` section."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal


@dataclass(frozen=True)
class RecorderConfig:
    out_dir: Path = Path("sessions")
    image_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: int = field(default=90, metadata={"min": 1, "max": 100})
    #: store frames scaled by this factor (1.0 = as captured).
    image_scale: float = field(default=1.0, metadata={"gt": 0.0, "max": 1.0})
    encode_workers: int = field(default=2, metadata={"min": 1, "max": 32})
    queue_frames: int = field(default=64, metadata={"min": 2, "max": 10000})
    base_rate_hz: float = field(default=100.0, metadata={"gt": 0.0, "max": 2000.0})
    arm_rate_hz: float = field(default=10.0, metadata={"gt": 0.0, "max": 1000.0})
    #: refuse to start with less free disk than this.
    min_free_disk_mb: float = field(default=500.0, metadata={"min": 0.0})
    #: stop cleanly (keeping everything written) when free disk falls below this.
    stop_free_disk_mb: float = field(default=100.0, metadata={"min": 0.0})
    fsync_interval_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    #: base or arm samples whose stamps are further apart than this are a gap in the stream (a
    #: link that dropped, a stalled device): noted as a ``base_gap`` / ``arm_gap`` event.
    stream_gap_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})
