"""The ``recorder:`` section: how ``youbotloc record`` writes a session."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal


@dataclass(frozen=True)
class RecorderConfig:
    """How ``youbotloc record`` samples the devices and writes a session (``recorder:``).

    Attributes:
        out_dir: where a session goes without --out (as session-UTCDATE-TIME).
        image_format: frame file format: jpeg or png.
        jpeg_quality: JPEG quality 1-100.
        image_scale: store frames scaled by this factor (1.0: as captured).
        encode_workers: threads that encode frames.
        queue_frames: frames waiting to be encoded at most (beyond: dropped, counted).
        base_rate_hz: how often the base's odometry is read.
        arm_rate_hz: how often the arm's joints are read.
        min_free_disk_mb: refuse to start with less free disk than this.
        stop_free_disk_mb: stop cleanly (keeping everything written) when free disk falls
            below this.
        fsync_interval_s: how often the logs are flushed to disk.
        stream_gap_s: base or arm samples whose stamps are further apart than this are a gap
            in the stream (a link that dropped, a stalled device): noted as a base_gap /
            arm_gap event.
    """

    out_dir: Path = Path("sessions")
    image_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: int = field(default=90, metadata={"min": 1, "max": 100})
    image_scale: float = field(default=1.0, metadata={"gt": 0.0, "max": 1.0})
    encode_workers: int = field(default=2, metadata={"min": 1, "max": 32})
    queue_frames: int = field(default=64, metadata={"min": 2, "max": 10000})
    base_rate_hz: float = field(default=100.0, metadata={"gt": 0.0, "max": 2000.0})
    arm_rate_hz: float = field(default=10.0, metadata={"gt": 0.0, "max": 1000.0})
    min_free_disk_mb: float = field(default=500.0, metadata={"min": 0.0})
    stop_free_disk_mb: float = field(default=100.0, metadata={"min": 0.0})
    fsync_interval_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    stream_gap_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})
