"""Labelling the frames of recorded sessions: the first steps of ``dataset build``
(:mod:`.build`).

:func:`resolve_label_source` picks the label source; :func:`label_sessions` gives each session
a :class:`SessionLabels`: the label track mapped to the frames' clock (the clock model refitted
from ``clock.jsonl`` for remote stamps), a pose interpolated at every frame's capture time
(:mod:`.interpolate`), the frames outside the label log, across a label gap, outside the time
windows or with a broken image rejected and counted by reason (:func:`kept_frames`), and the
poses optionally moved from the base centre to the camera with the arm kinematics.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from youbotloc.config.dataset import DatasetBuildConfig
from youbotloc.dataset.interpolate import REASONS, interpolate_poses, label_gaps
from youbotloc.dataset.labels import (
    ExternalLabels,
    LabelTrack,
    auto_label_source,
    frame_source,
    simulated_arm,
    track_for,
)
from youbotloc.errors import DatasetError, ImageError, UsageError
from youbotloc.images import probe_image
from youbotloc.record.session import Session
from youbotloc.youbot.kinematics import camera_in_base, mount_transform

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Window:
    """A time window in seconds since the session's first frame; ``keep`` or drop."""

    start_s: float
    end_s: float
    keep: bool = True

    @classmethod
    def parse(cls, text: str, keep: bool = True) -> Window:
        """``START:END`` seconds (either side may be empty: ``:1200`` = the first 20 min)."""
        a, sep, b = text.partition(":")
        try:
            if not sep:
                raise ValueError
            start = float(a) if a.strip() else 0.0
            end = float(b) if b.strip() else math.inf
        except ValueError as err:
            raise UsageError(f"time window {text!r}: expected START:END in seconds "
                             "(e.g. 0:1200)") from err
        given = [v for v, t in ((start, a), (end, b)) if t.strip()]
        if not all(math.isfinite(v) and abs(v) <= 1e9 for v in given):
            raise UsageError(f"time window {text!r}: the ends must be finite numbers of "
                             "seconds (leave one out for an open end)")
        if end <= start:
            raise UsageError(f"time window {text!r}: end must be after start")
        return cls(start, end, keep)


def camera_poses_2d(x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                    t_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`youbotloc.youbot.kinematics.base_to_camera_2d`."""
    c, s = np.cos(yaw), np.sin(yaw)
    px, py = t_base_cam[0, 3], t_base_cam[1, 3]
    zx, zy = t_base_cam[0, 2], t_base_cam[1, 2]
    if math.hypot(zx, zy) < 1e-9:
        zx, zy = -t_base_cam[0, 1], -t_base_cam[1, 1]
    cx = x + c * px - s * py
    cy = y + s * px + c * py
    heading = yaw + math.atan2(zy, zx)
    return cx, cy, np.arctan2(np.sin(heading), np.cos(heading))


def _session_transform(sess: Session) -> tuple[np.ndarray | None, list[float] | None]:
    q = sess.arm_pose
    if q is None:
        return None, None
    mount = sess.meta.get("camera_mount") or (sess.meta.get("config") or {}).get(
        "camera_mount") or {}
    xyz = mount.get("xyz", (0.0, 0.0, 0.10))
    rpy = mount.get("rpy", (0.0, 0.0, 0.0))
    return camera_in_base(q, mount_transform(xyz, rpy)), [float(v) for v in q]


def _windows_mask(rel_s: np.ndarray, windows: Sequence[Window]) -> np.ndarray:
    keeps = [w for w in windows if w.keep]
    ok = np.ones(rel_s.shape, dtype=bool)
    if keeps:
        ok[:] = False
        for w in keeps:
            ok |= (rel_s >= w.start_s) & (rel_s < w.end_s)
    for w in windows:
        if not w.keep:
            ok &= ~((rel_s >= w.start_s) & (rel_s < w.end_s))
    return ok


#: the largest label coordinate (m) taken as a real pose; farther is a corrupt record
MAX_ABS_LABEL_M = 1.0e4


#: why a frame's file is not kept (:mod:`youbotloc.images`), as counted in the summary
IMAGE_REASONS = ("unreadable_image", "truncated_image", "image_too_large", "size_mismatch")


def frame_problems(sess: Session, rows: np.ndarray, workers: int = 2) -> list[str]:
    """For each of ``rows`` of the session's frame table, why its image file cannot be kept
    (one of :data:`IMAGE_REASONS`), or ``""``: the header is read for the size (which must be
    the one the recorder wrote down) and the end for a cut-off file, never the pixels."""
    fr = sess.frames

    def one(i: int) -> str:
        try:
            hdr = probe_image(sess.path / str(fr["file"][i]))
        except ImageError as err:
            return err.reason
        w, h = int(fr["width"][i]), int(fr["height"][i])
        return "size_mismatch" if w > 0 and h > 0 and hdr.size != (w, h) else ""

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        return list(pool.map(one, (int(i) for i in rows)))


@dataclass(frozen=True)
class SessionLabels:
    """One session's share of the dataset (:func:`label_session`): a label for every frame,
    which frames keep theirs, and what was counted on the way."""

    session: Session
    name: str                      # unique in the dataset (a repeated name gets ``_1``...)
    keep: np.ndarray               # bool, per row of the session's frame table
    x: np.ndarray                  # the labels (m, m, rad), locating ``frame``
    y: np.ndarray
    yaw: np.ndarray
    frame: str                     # ``base`` or ``camera``
    t_base_cam: np.ndarray | None  # the camera in the base frame (arm pose and mount)
    arm_q: list[float] | None      # the session's arm viewing pose
    #: the base poses before the move to the camera, for the frames' 6-DoF ``T_map_cam``
    base_poses: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    correction: dict[str, Any]     # how the label stamps were mapped to the frames' clock
    rejected: dict[str, int]       # frames not kept, by reason
    label_gaps: int
    max_label_gap_s: float
    warnings: tuple[str, ...] = ()

    @property
    def rows(self) -> np.ndarray:
        """The kept rows of the session's frame table."""
        return np.flatnonzero(self.keep)


def reject_counts() -> dict[str, int]:
    """Every reason a frame is not kept, at zero (the summary lists them all)."""
    return {name: 0 for code, name in REASONS.items() if code} | {
        "non_finite_label": 0, "absurd_label": 0, "window": 0} | {r: 0 for r in IMAGE_REASONS}


def resolve_label_source(source: str, sessions: list[Session],
                         external: ExternalLabels | None) -> str:
    """Step 1: the label source (``auto``: :func:`~youbotloc.dataset.labels.auto_label_source`);
    ``external`` without a pose log is refused before any work."""
    if source == "auto":
        source = auto_label_source(sessions, external=external is not None)
    if source == "external" and external is None:
        raise DatasetError("label source 'external' needs a pose log (--labels-file)")
    return source


def label_sessions(sessions: list[Session], source: str, external: ExternalLabels | None,
                   cfg: DatasetBuildConfig, windows: Sequence[Window]) -> list[SessionLabels]:
    """Step 2: :func:`label_session` for each session, under a name unique in the dataset."""
    out: list[SessionLabels] = []
    names_seen: dict[str, int] = {}
    for sess in sessions:
        if not sess.finished:
            log.warning("session %s is unfinished (recorder killed or still running); using "
                        "the %d frames written", sess.path, sess.frames["t_ns"].size)
        n = names_seen.get(sess.name, 0)
        names_seen[sess.name] = n + 1
        name = sess.name if n == 0 else f"{sess.name}_{n}"
        out.append(label_session(sess, name, source, external, cfg, windows))
    return out


def label_session(sess: Session, name: str, source: str, external: ExternalLabels | None,
                  cfg: DatasetBuildConfig, windows: Sequence[Window]) -> SessionLabels:
    """A label for every frame of one session: the label track mapped to the frames' clock,
    a pose interpolated at each capture time, the frames that cannot keep one counted by
    reason (:func:`kept_frames`), and unless ``base_frame`` the poses moved from the base
    centre to the camera."""
    track: LabelTrack = track_for(sess, source, external, correct=cfg.time_correction)
    tol_ns = int(round(cfg.tolerance_s * 1e9))
    x, y, yaw, reason = interpolate_poses(sess.frames["t_ns"], track.t_ns, track.x, track.y,
                                          track.yaw, max_gap_ns=tol_ns)
    rejected = reject_counts()
    keep = kept_frames(sess, x, y, yaw, reason, windows, rejected, cfg.workers)
    gaps, max_gap = label_gaps(track.t_ns, tol_ns)
    t_bc, q = _session_transform(sess)
    frame = track.frame
    base_poses = (x, y, yaw) if frame == "base" and t_bc is not None else None
    warnings: list[str] = []
    if frame == "base" and not cfg.base_frame:
        if t_bc is None:
            raise DatasetError(f"{sess.path}: no arm pose recorded; cannot move labels to "
                               "the camera (pass --base-frame to keep base poses)")
        fsrc = frame_source(sess)
        if fsrc in ("replay", "camera") and simulated_arm(sess):
            warnings.append(
                f"{name}: labels moved to the camera by the simulated arm's pose and "
                f"mount, but the frames came from a {fsrc} camera; if the poses already "
                "locate the camera pass --labels-frame camera (or --base-frame)")
        x, y, yaw = camera_poses_2d(x, y, yaw, t_bc)
        frame = "camera"
    return SessionLabels(sess, name, keep, x, y, yaw, frame, t_bc, q, base_poses,
                         dict(track.correction), rejected, gaps, max_gap, tuple(warnings))


def kept_frames(sess: Session, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                reason: np.ndarray, windows: Sequence[Window], rejected: dict[str, int],
                workers: int) -> np.ndarray:
    """Which frames keep their label (bool per frame row): within the label log and no gap
    (``reason`` 0), finite and not absurd, inside the time windows, and with an image file
    that is whole and of the recorded size. Each other frame is counted in ``rejected`` under
    the first reason that stops it."""
    for code, rname in REASONS.items():
        if code:
            rejected[rname] += int(np.sum(reason == code))
    ok = reason == 0
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
        absurd = finite & ((np.abs(x) > MAX_ABS_LABEL_M) | (np.abs(y) > MAX_ABS_LABEL_M))
    rejected["non_finite_label"] += int(np.sum(ok & ~finite))
    rejected["absurd_label"] += int(np.sum(ok & absurd))
    ok &= finite & ~absurd
    tq = sess.frames["t_ns"]
    if windows and tq.size:
        wmask = _windows_mask((tq - tq[0]) / 1e9, windows)
        rejected["window"] += int(np.sum(ok & ~wmask))
        ok &= wmask
    rows_ok = np.flatnonzero(ok)
    for i, why in zip(rows_ok, frame_problems(sess, rows_ok, workers)):
        if why:
            rejected[why] += 1
            ok[i] = False
    return ok
