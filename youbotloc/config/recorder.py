"""The ``recorder:`` section: how ``youbotloc record`` writes a session."""

from __future__ import annotations

import math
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
        queue_s: how much the encode queue holds, in seconds of the camera's frames at the
            rate it negotiated (VGA stereo at 100 fps: 100 frames, about 150 MB; HD720 stereo
            at 60 fps: 60 frames, about 330 MB). A frame that finds it full is dropped and
            counted.
        queue_frames: a fixed number of frames for the queue instead of ``queue_s`` (none: from
            ``queue_s``; also used, as 64, for a camera that reports no frame rate).
        camera_hold_s: how late the recorder may take a frame from the camera without losing
            it: the camera holds this much of its newest frames (at its negotiated rate, at
            least 2; 4 for a camera that reports no rate), so a recorder thread that wakes late
            on a busy machine takes every frame in order. Beyond, a frame is skipped, counted
            (``cam_skipped``).
        base_rate_hz: how often the base's odometry is read.
        arm_rate_hz: how often the arm's joints are read.
        min_free_disk_mb: refuse to start with less free disk than this.
        stop_free_disk_mb: stop cleanly (keeping everything written) when free disk falls
            below this.
        fsync_interval_s: how often the logs are flushed to disk.
        frame_writeback: when frame files go to the disk. ``early``: each file's write-out
            starts as it is written and its pages leave the page cache a second or two later,
            so a long recording (HD720 stereo writes 33 MB/s) never piles up gigabytes of dirty
            pages whose write-out stalls the whole process for seconds. ``kernel``: leave it to
            the kernel's dirty-page writeback (``vm.dirty_*``).
        stream_gap_s: base or arm samples whose stamps are further apart than this are a gap
            in the stream (a link that dropped, a stalled device): noted as a base_gap /
            arm_gap event.
    """

    out_dir: Path = Path("sessions")
    image_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: int = field(default=90, metadata={"min": 1, "max": 100})
    image_scale: float = field(default=1.0, metadata={"gt": 0.0, "max": 1.0})
    encode_workers: int = field(default=2, metadata={"min": 1, "max": 32})
    queue_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 60.0})
    queue_frames: int | None = field(default=None, metadata={"min": 2, "max": 10000})
    camera_hold_s: float = field(default=0.1, metadata={"gt": 0.0, "max": 2.0})
    base_rate_hz: float = field(default=100.0, metadata={"gt": 0.0, "max": 2000.0})
    arm_rate_hz: float = field(default=10.0, metadata={"gt": 0.0, "max": 1000.0})
    min_free_disk_mb: float = field(default=500.0, metadata={"min": 0.0})
    stop_free_disk_mb: float = field(default=100.0, metadata={"min": 0.0})
    fsync_interval_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    frame_writeback: Literal["early", "kernel"] = "early"
    stream_gap_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})

    def queue_size(self, fps: object) -> int:
        """Frames the encode queue holds for a camera at ``fps`` (its ``describe()["fps"]``):
        ``queue_frames`` when set, else ``queue_s`` of frames (at least 2); 64 when the
        camera reports no usable rate."""
        rate = usable_fps(fps)
        if self.queue_frames is not None:
            return self.queue_frames
        if rate is None:
            return UNKNOWN_RATE_FRAMES
        return min(10000, max(2, math.ceil(self.queue_s * rate)))

    def camera_hold(self, fps: object) -> int:
        """Frames the camera holds for the recorder at ``fps``: ``camera_hold_s`` of frames
        (at least 2), 4 when the camera reports no usable rate."""
        rate = usable_fps(fps)
        if rate is None:
            return UNKNOWN_RATE_HOLD
        return min(1000, max(2, math.ceil(self.camera_hold_s * rate)))


def usable_fps(fps: object) -> float | None:
    """A camera's reported frame rate when it is a believable number, else ``None``."""
    if isinstance(fps, (int, float)) and not isinstance(fps, bool) and math.isfinite(fps) \
            and 0 < fps <= MAX_CAMERA_FPS:
        return float(fps)
    return None


#: the queue's size, in frames, for a camera that reports no frame rate (a replay)
UNKNOWN_RATE_FRAMES = 64
#: the frames a camera that reports no frame rate holds for the recorder
UNKNOWN_RATE_HOLD = 4
#: a reported frame rate above this is not believed (the ZED's fastest mode is 100 fps)
MAX_CAMERA_FPS = 1000.0
