"""The recorder's live status: what it knows every second, and the one-line rendering."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RecordStatus:
    """A snapshot of a running recording.

    Attributes:
        elapsed_s: recording time so far (on the recorder's clock).
        frames: frames written.
        fps: frames written per second over the last status interval.
        cam_dropped: frames the camera driver lost (its own counter).
        rec_dropped: frames the recorder had to drop (encode queue full).
        queue: frames waiting to be encoded.
        base_samples: base samples written.
        joint_samples: joint samples written.
        offset_ms: latest measured remote-minus-local clock offset, ``None`` before the first.
        disk_used_bytes: bytes written to the session so far.
        disk_free_bytes: free space left on the session's filesystem.
        refused_readings: base/arm readings refused as non-finite or absurd (by reason in
            the session's ``counts.rejected_readings``).
    """

    elapsed_s: float
    frames: int
    fps: float
    cam_dropped: int
    rec_dropped: int
    queue: int
    base_samples: int
    joint_samples: int
    offset_ms: float | None
    disk_used_bytes: int
    disk_free_bytes: int
    refused_readings: int = 0


def _mb(n: int) -> str:
    if n >= 10 * 1024 ** 3:
        return f"{n / 1024 ** 3:.0f}G"
    if n >= 1024 ** 3:
        return f"{n / 1024 ** 3:.1f}G"
    return f"{n / 1024 ** 2:.0f}M"


def format_status(st: RecordStatus) -> str:
    """One line: ``00:01:05 frames 1950 30.0 fps drops cam 0 rec 0 | odo 6500 | offset +0.35 ms
    | disk 120M used 40G free``."""
    t = int(st.elapsed_s)
    off = "   --   " if st.offset_ms is None else f"{st.offset_ms:+8.2f}"
    return (f"{t // 3600:02d}:{t // 60 % 60:02d}:{t % 60:02d} frames {st.frames:7d} "
            f"{st.fps:5.1f} fps drops cam {st.cam_dropped} rec {st.rec_dropped} q {st.queue:3d}"
            f" | base {st.base_samples} arm {st.joint_samples}"
            + (f" refused {st.refused_readings}" if st.refused_readings else "")
            + f" | offset {off} ms"
            f" | disk {_mb(st.disk_used_bytes)} used {_mb(st.disk_free_bytes)} free")
