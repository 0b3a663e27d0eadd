"""The session's metadata: ``session.json`` at the start (set-up, devices, camera geometry) and
at the end (state, stop reason, counts), and the counters behind ``counts``."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import socket
import sys
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc import __version__
from youbotloc.clock import Clock, RealtimeClock, utc_now_iso
from youbotloc.config import Config
from youbotloc.record import session as fmt
from youbotloc.youbot.kinematics import camera_in_base, mount_from_config

log = logging.getLogger(__name__)

#: the stop reasons that are a session state of their own; every other one is ``finished``
_STATES = {"disk_full": "disk_full", "error": "error"}


@dataclass
class Counters:
    """What a recording counted so far (threads update it under :attr:`lock`)."""

    frames: int = 0
    rec_dropped: int = 0
    cam_dropped: int = 0
    base: int = 0
    joints: int = 0
    gt: int = 0
    bytes: int = 0
    passthrough: int = 0
    right: int = 0
    #: readings refused by the number gate, ``"base non_finite"`` -> count
    rejected: dict[str, int] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def counts(self) -> dict[str, Any]:
        """``session.json``'s ``counts`` (and the ``stop`` event's)."""
        with self.lock:
            return {"frames": self.frames, "rec_dropped": self.rec_dropped,
                    "cam_dropped": self.cam_dropped, "base_samples": self.base,
                    "joint_samples": self.joints, "ground_truth_samples": self.gt,
                    "frame_bytes": self.bytes, "frames_stored_as_source": self.passthrough,
                    "right_frames": self.right, "rejected_readings": dict(self.rejected)}


def session_state(stop_reason: str) -> str:
    """The ``state`` a finished recording's ``session.json`` gets for its stop reason."""
    return _STATES.get(stop_reason, "finished")


def versions() -> dict[str, str]:
    """The software that wrote the session."""
    out = {"youbotloc": __version__, "python": platform.python_version(),
           "numpy": np.__version__, "platform": platform.platform()}
    with contextlib.suppress(Exception):
        import cv2
        out["opencv"] = cv2.__version__
    return out


def camera_geometry(desc: dict[str, Any], scale: float = 1.0) -> dict[str, Any]:
    """session.json ``camera`` keys for what the camera reports (``desc``, its
    :meth:`~youbotloc.interfaces.Device.describe`): ``intrinsics``
    (``fx, fy, cx, cy, width, height`` of the recorded left eye, scaled by ``scale``) when it
    knows them, and ``stereo: {"baseline_m"}`` when its frames carry the right eye."""
    out: dict[str, Any] = {}
    intr: dict[str, Any] = (desc["intrinsics"] if isinstance(desc.get("intrinsics"), dict)
                            else desc)
    try:
        k = {n: float(intr[n]) for n in ("fx", "fy", "cx", "cy", "width", "height")}
    except (KeyError, TypeError, ValueError):
        k = {}
    if k and all(math.isfinite(v) for v in k.values()):
        w = max(1, round(k["width"] * scale))
        h = max(1, round(k["height"] * scale))
        sx, sy = w / k["width"], h / k["height"]
        # pixel centres: a scaled image's principal point moves by half a pixel's change
        out["intrinsics"] = {"fx": k["fx"] * sx, "fy": k["fy"] * sy,
                             "cx": (k["cx"] + 0.5) * sx - 0.5, "cy": (k["cy"] + 0.5) * sy - 0.5,
                             "width": w, "height": h}
    if desc.get("stereo") is True or desc.get("both_eyes") is True:
        b = desc.get("baseline_m")
        try:
            baseline = float(b)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            baseline = math.nan
        if math.isfinite(baseline) and baseline > 0:
            out["stereo"] = {"baseline_m": baseline}
        else:
            log.warning("the camera delivers a right eye but reports no baseline; "
                        "session.json records no stereo baseline")
    return out


def _stamp(clock: Clock) -> dict[str, Any]:
    t_real = RealtimeClock().now_ns()
    return {"host_mono_ns": clock.now_ns(), "clock": clock.name, "host_realtime_ns": t_real,
            "utc": utc_now_iso(t_real)}


def start_meta(cfg: Config, out: Path, clock: Clock, devices: Mapping[str, Any],
               q: list[float] | None, drive: Sequence[Any] | None) -> dict[str, Any]:
    """``session.json`` as written when the recording starts (``state: recording``).

    Args:
        cfg: the set-up.
        out: the session folder.
        clock: the recorder's clock.
        devices: ``base``, ``arm`` and ``camera`` drivers (``None`` when not recorded).
        q: the arm's joint angles read at the start, or ``None``.
        drive: the route legs, or ``None``.
    """
    rc = cfg.recorder
    cam = devices.get("camera")
    cam_desc = cam.describe() if cam is not None else {}
    m = cfg.camera_mount
    return {
        "format": fmt.FORMAT, "version": fmt.VERSION, "name": out.name,
        "state": "recording", "host": socket.gethostname(), "pid": os.getpid(),
        "argv": sys.argv, "software": versions(), "config": cfg.to_dict(),
        "config_file": str(cfg.path) if cfg.path else None,
        "devices": {k: (d.describe() if (d := devices.get(k)) else None)
                    for k in ("base", "arm", "camera")},
        "camera": {"mode": cam_desc.get("mode"), "eye": cam_desc.get("eye", "left"),
                   "width": cam_desc.get("width"), "height": cam_desc.get("height"),
                   "fps": cam_desc.get("fps"),
                   "calibration": cam_desc.get("calibration"),
                   "image_format": rc.image_format,
                   "jpeg_quality": rc.jpeg_quality, "image_scale": rc.image_scale,
                   **camera_geometry(cam_desc, rc.image_scale)},
        "arm": {"q": q, "q_at": "start"},
        "camera_mount": {"xyz": list(m.xyz), "rpy": list(m.rpy)},
        "camera_in_base": None if q is None else
        camera_in_base(q, mount_from_config(m)).round(9).tolist(),
        "timesync": {"remote": cfg.timesync.remote},
        "start": _stamp(clock),
        "drive": drive,
    }


def device_stats(devices: Mapping[str, Any]) -> dict[str, Any]:
    """What the base and arm drivers refused by reason (a shim link's MAC, replay and number
    checks: ``describe()["stats"]``), as it stands now."""
    out = {}
    for k in ("base", "arm"):
        d = devices.get(k)
        with contextlib.suppress(Exception):
            st = d.describe().get("stats") if d is not None else None
            if st:
                out[k] = st
    return out


def end_meta(meta: dict[str, Any], *, stop_reason: str, counts: dict[str, Any],
             joint_q: Sequence[Sequence[float]], devices: Mapping[str, Any] | None,
             offset_ms: float | None, clock: Clock) -> None:
    """Complete ``meta`` (the start's) for the final ``session.json``: the arm's median pose,
    the drivers' statistics, state, stop reason, counts, the last clock offset and the end."""
    if joint_q:
        med = np.median(np.asarray(joint_q), axis=0)
        meta.setdefault("arm", {})["q_median"] = [float(v) for v in med]
        if meta["arm"].get("q") is None:
            meta["arm"]["q"] = [float(v) for v in med]
            meta["arm"]["q_at"] = "median"
    if devices is not None:
        stats = device_stats(devices)
        if stats:
            meta["device_stats"] = stats
    meta.update(state=session_state(stop_reason), stop_reason=stop_reason, counts=counts,
                clock_offset_ms=offset_ms, end=_stamp(clock))
