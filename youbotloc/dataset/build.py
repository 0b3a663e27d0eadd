"""``youbotloc dataset build``: sessions in, a labelled dataset (:mod:`.format`) out.

For each session: pick the label track (:mod:`.labels`), map its stamps to the frames' clock
(the clock model refitted from ``clock.jsonl`` for remote stamps), interpolate a pose at every
frame's capture time (:mod:`.interpolate`), reject frames outside the label log, across a label
gap or outside the time windows (counted by reason), optionally move the pose from the base
centre to the camera with the arm kinematics, and write labels, images, splits and manifest.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc import __version__
from youbotloc.dataset import format as dfmt
from youbotloc.dataset.interpolate import REASONS, interpolate_poses, label_gaps
from youbotloc.dataset.labels import (
    ExternalLabels,
    LabelTrack,
    frame_source,
    simulated_arm,
    track_for,
)
from youbotloc.dataset.plot import plot_trajectory
from youbotloc.errors import DatasetError, ImageError, UsageError
from youbotloc.files import file_sha256
from youbotloc.geometry import planar_to_matrix
from youbotloc.images import probe_image, read_image
from youbotloc.record.session import Session
from youbotloc.types import parse_size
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


@dataclass
class BuildSummary:
    """What :func:`build_dataset` did."""

    out: Path
    total: int = 0
    kept: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    span_s: float = 0.0
    label_gaps: int = 0
    max_label_gap_s: float = 0.0
    plot: Path | None = None
    sessions: list[str] = field(default_factory=list)
    unfinished: list[str] = field(default_factory=list)
    label_source: str = ""
    label_frame: str = ""
    time_correction: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def line(self) -> str:
        """One line: kept, rejected, span."""
        rej = sum(self.rejected.values())
        return (f"{self.kept} of {self.total} frames labelled ({self.label_source}, "
                f"{self.label_frame} frame), {rej} rejected, {self.span_s / 60:.1f} min "
                f"-> {self.out}")

    def format(self) -> str:
        """The summary printed by the CLI."""
        lines = [f"dataset {self.out}: {self.kept} of {self.total} frames kept "
                 f"({self.label_source} labels, {self.label_frame} frame)"]
        for reason, n in sorted(self.rejected.items()):
            if n:
                lines.append(f"  rejected {n:7d}  {reason}")
        lines.append(f"  time span {self.span_s / 60:.1f} min over {len(self.sessions)} "
                     f"session(s)")
        lines.append(f"  label gaps over tolerance: {self.label_gaps} "
                     f"(longest {self.max_label_gap_s:.3f} s)")
        for tc in self.time_correction:
            extra = ""
            if "offset_ms_start" in tc:
                extra = f", offset {tc['offset_ms_start']:+.2f} ms at start"
            lines.append(f"  time correction {tc.get('session')}: {tc.get('method')}{extra}")
        if self.unfinished:
            lines.append(f"  unfinished session(s) used as far as written: "
                         f"{', '.join(self.unfinished)}")
        if self.plot:
            lines.append(f"  trajectory plot: {self.plot}")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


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


def _resize_to(src: Path, dst: Path, size: tuple[int, int]) -> None:
    import cv2
    img = read_image(src)
    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.suffix == ".png":
        ok, buf = cv2.imencode(".png", small)
    else:
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise DatasetError(f"{src}: cannot encode resized image")
    dst.write_bytes(buf.tobytes())


def parse_image_size(text: str) -> tuple[int, int]:
    """``--image-size WIDTHxHEIGHT`` (``336x188``) to ``(width, height)``."""
    return parse_size(text, what="--image-size", min_side=8)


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


def _right_ok(path: Path, size: tuple[int, int]) -> bool:
    """Whether a right eye can be carried: whole, and the left eye's size."""
    try:
        return probe_image(path).size == size
    except ImageError:
        return False


def session_intrinsics(sess: Session) -> tuple[tuple[float, float, float, float],
                                               tuple[int, int] | None] | None:
    """``((fx, fy, cx, cy), (width, height) they are for)`` from session.json's camera
    ``intrinsics`` (or a ``calibration`` with all four), or ``None``."""
    cam = sess.camera
    for key in ("intrinsics", "calibration"):
        k = cam.get(key)
        if not isinstance(k, dict):
            continue
        try:
            v = tuple(float(k[n]) for n in ("fx", "fy", "cx", "cy"))
        except (KeyError, TypeError, ValueError):
            continue
        if not all(math.isfinite(a) for a in v) or v[0] <= 0 or v[1] <= 0:
            raise DatasetError(f"{sess.path}: camera {key} not positive and finite: {v}")
        wh = None
        if k.get("width") and k.get("height"):
            wh = (int(k["width"]), int(k["height"]))
        elif cam.get("width") and cam.get("height"):
            wh = (int(cam["width"]), int(cam["height"]))
        return v, wh  # type: ignore[return-value]
    return None


def scale_intrinsics(k: tuple[float, float, float, float], src: tuple[int, int],
                     dst: tuple[int, int]) -> dict[str, float]:
    """Intrinsics of an image resized from ``src`` to ``dst`` (width, height), pixel centres
    at integer coordinates (so ``c' = (c + 0.5) * s - 0.5``)."""
    sx, sy = dst[0] / src[0], dst[1] / src[1]
    fx, fy, cx, cy = k
    return {"fx": fx * sx, "fy": fy * sy, "cx": (cx + 0.5) * sx - 0.5,
            "cy": (cy + 0.5) * sy - 0.5}


def build_dataset(sessions: Sequence[str | Path], out: str | Path, *,
                  label_source: str = "ground_truth", external: ExternalLabels | None = None,
                  to_camera: bool = True, image_size: tuple[int, int] | None = None,
                  windows: Sequence[Window] | None = None, tolerance_s: float = 0.1,
                  overwrite: bool = False, time_correction: bool = True,
                  select_fraction: float = 0.1, test_fraction: float = 0.1, seed: int = 0,
                  split_pattern: dfmt.BlockPattern | str = dfmt.DEFAULT_BLOCK_PATTERN,
                  plot: bool = True,
                  workers: int = 2) -> BuildSummary:
    """Build a dataset folder from one or more sessions.

    The dataset is written into a temporary sibling of ``out`` and renamed at the end, so a
    failed build leaves nothing half-written.

    Args:
        sessions: session folders (an unfinished one is used as far as it was written).
        out: the dataset folder (refused if not empty unless ``overwrite``).
        label_source: ``ground_truth``, ``odometry`` or ``external``.
        external: the pose log for ``external``.
        to_camera: move base poses to the camera with the session's arm pose and mount.
        image_size: ``(width, height)`` to store resized images; ``None`` links the originals.
        windows: time windows (seconds since each session's first frame) to keep or drop.
        tolerance_s: the largest gap between the two label samples around a frame.
        overwrite: allow writing into a non-empty ``out``.
        time_correction: map remote label stamps to the host clock (off only for comparison).
        select_fraction, test_fraction, seed: the random split.
        split_pattern: the time-block split (:func:`youbotloc.dataset.format.parse_block_pattern`).
        plot: write ``trajectory.png``.
        workers: threads for resizing images.

    Raises:
        DatasetError: no usable session, unreadable labels, or nothing kept.
        SessionError: a session folder is missing or corrupt.
    """
    t_start = time.monotonic()
    pattern = (dfmt.parse_block_pattern(split_pattern) if isinstance(split_pattern, str)
               else split_pattern)
    dfmt.check_fractions(select_fraction, test_fraction)
    if not sessions:
        raise UsageError("dataset build needs at least one session")
    if not (math.isfinite(tolerance_s) and tolerance_s > 0):
        raise UsageError("--tolerance must be positive")
    windows = list(windows or [])
    opened = [Session.open(p) for p in sessions]
    out = Path(out)
    dfmt.check_out(out, overwrite=overwrite)
    summary = BuildSummary(out=out, label_source=label_source)
    tol_ns = int(round(tolerance_s * 1e9))
    reasons_total = {name: 0 for code, name in REASONS.items() if code} | {
        "non_finite_label": 0, "absurd_label": 0, "window": 0} | {
        r: 0 for r in IMAGE_REASONS}

    plans = []
    names_seen: dict[str, int] = {}
    for sess in opened:
        if not sess.finished:
            log.warning("session %s is unfinished (recorder killed or still running); using "
                        "the %d frames written", sess.path, sess.frames["t_ns"].size)
            summary.unfinished.append(sess.name)
        n = names_seen.get(sess.name, 0)
        names_seen[sess.name] = n + 1
        sname = sess.name if n == 0 else f"{sess.name}_{n}"
        track: LabelTrack = track_for(sess, label_source, external, correct=time_correction)
        fr = sess.frames
        tq = fr["t_ns"]
        summary.total += int(tq.size)
        x, y, yaw, reason = interpolate_poses(tq, track.t_ns, track.x, track.y, track.yaw,
                                              max_gap_ns=tol_ns)
        for code, name in REASONS.items():
            if code:
                reasons_total[name] += int(np.sum(reason == code))
        ok = reason == 0
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
            absurd = finite & ((np.abs(x) > MAX_ABS_LABEL_M) | (np.abs(y) > MAX_ABS_LABEL_M))
        reasons_total["non_finite_label"] += int(np.sum(ok & ~finite))
        reasons_total["absurd_label"] += int(np.sum(ok & absurd))
        ok &= finite & ~absurd
        if windows and tq.size:
            wmask = _windows_mask((tq - tq[0]) / 1e9, windows)
            reasons_total["window"] += int(np.sum(ok & ~wmask))
            ok &= wmask
        rows_ok = np.flatnonzero(ok)
        for i, why in zip(rows_ok, frame_problems(sess, rows_ok, workers)):
            if why:
                reasons_total[why] += 1
                ok[i] = False
        g, gmax = label_gaps(track.t_ns, tol_ns)
        summary.label_gaps += g
        summary.max_label_gap_s = max(summary.max_label_gap_s, gmax)
        t_bc, q = _session_transform(sess)
        frame = track.frame
        t_map_cam = None
        if frame == "base" and t_bc is not None:
            t_map_cam = (x, y, yaw)  # base poses before the move: planar(base) @ T_base_cam
        if to_camera and frame == "base":
            if t_bc is None:
                raise DatasetError(f"{sess.path}: no arm pose recorded; cannot move labels to "
                                   "the camera (pass --base-frame to keep base poses)")
            fsrc = frame_source(sess)
            if fsrc in ("replay", "camera") and simulated_arm(sess):
                summary.warnings.append(
                    f"{sname}: labels moved to the camera by the simulated arm's pose and "
                    f"mount, but the frames came from a {fsrc} camera; if the poses already "
                    "locate the camera pass --labels-frame camera (or --base-frame)")
            x, y, yaw = camera_poses_2d(x, y, yaw, t_bc)
            frame = "camera"
        summary.label_frame = frame
        summary.time_correction.append({"session": sname, **track.correction})
        plans.append((sess, sname, ok, x, y, yaw, t_bc, q, frame, t_map_cam))

    frames_kept = sum(int(p[2].sum()) for p in plans)
    summary.rejected = reasons_total
    if frames_kept == 0:
        raise DatasetError(f"no frame could be labelled ({summary.total} frames; rejected: "
                           + ", ".join(f"{k} {v}" for k, v in reasons_total.items() if v)
                           + "); check --labels, --tolerance and --keep")
    if len({p[8] for p in plans}) > 1:
        raise DatasetError("sessions give labels in different frames (base and camera)")

    # image size: given, or the sessions' (which must agree)
    sizes = set()
    for sess, *_ in plans:
        fr = sess.frames
        if fr["width"].size:
            sizes.add((int(fr["width"][0]), int(fr["height"][0])))
    if image_size is None and len(sizes) > 1:
        raise DatasetError(f"sessions have different image sizes {sorted(sizes)}; pass "
                           "--image-size WxH")
    src_wh = sizes.pop() if len(sizes) == 1 else None
    img_wh = image_size or src_wh or (0, 0)

    # camera facts: intrinsics (scaled to the stored size) and the stereo baseline
    first_sess = plans[0][0]
    kin = session_intrinsics(first_sess)
    intrinsics = None
    if kin is not None:
        k, k_wh = kin
        k_wh = k_wh or src_wh
        if k_wh and img_wh != (0, 0) and k_wh != img_wh:
            intrinsics = scale_intrinsics(k, k_wh, img_wh)
        else:
            intrinsics = dict(zip(("fx", "fy", "cx", "cy"), k))
    stereo = (first_sess.camera.get("stereo") or {}) if isinstance(
        first_sess.camera.get("stereo"), dict) else {}
    baseline = stereo.get("baseline_m")

    all_t: list[np.ndarray] = []
    split_t: list[np.ndarray] = []
    all_xy: list[tuple[np.ndarray, np.ndarray]] = []
    offset = 0
    jobs: list[tuple[Path, Path]] = []
    n_right = 0
    bad_right = 0
    with dfmt.staged_dataset(out, overwrite=overwrite) as tmp, \
            dfmt.DatasetWriter(tmp, overwrite=True) as w:
        for sess, sname, ok, x, y, yaw, t_bc, _q, _frame, base_xyyaw in plans:
            fr = sess.frames
            idx = np.flatnonzero(ok)
            for i in idx:
                fname = Path(str(fr["file"][i])).name
                src = sess.path / str(fr["file"][i])
                name = f"{sname}/{fname}"
                right_src = sess.path / dfmt.RIGHT_DIR / fname
                right_rel = ""
                has_right = right_src.exists()
                if has_right and not _right_ok(right_src, (int(fr["width"][i]),
                                                           int(fr["height"][i]))):
                    bad_right += 1  # the frame is kept without its right eye
                    has_right = False
                if image_size is None:
                    rel = w.add_image(src, name)
                    if has_right:
                        right_rel = w.add_image(right_src, name, folder=dfmt.RIGHT_DIR)
                else:
                    rel = f"{dfmt.IMAGES_DIR}/{name}"
                    jobs.append((src, tmp / rel))
                    if has_right:
                        right_rel = f"{dfmt.RIGHT_DIR}/{name}"
                        jobs.append((right_src, tmp / right_rel))
                n_right += bool(right_rel)
                t_map = None
                if base_xyyaw is not None and t_bc is not None:
                    bx, by, byaw = base_xyyaw
                    t_map = planar_to_matrix(float(bx[i]), float(by[i]), float(byaw[i])) @ t_bc
                geo = (dfmt.FrameGeometry(right=right_rel, t_map_cam=t_map)
                       if (right_rel or t_map is not None) else None)
                w.add(dfmt.LabelRow(rel, int(fr["t_ns"][i]), float(x[i]), float(y[i]),
                                    math.degrees(float(yaw[i])), sname, int(fr["seq"][i])),
                      geo)
            t_k = fr["t_ns"][idx]
            all_t.append(t_k)
            all_xy.append((x[idx], y[idx]))
            if t_k.size:
                st = t_k - t_k[0] + offset
                split_t.append(st)
                # the next session starts a new period of the pattern
                period_ns = int(pattern.period * 1e9) if pattern.unit == "s" else 1
                offset = (int(st[-1]) // period_ns + 1) * period_ns
        if jobs:
            with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
                list(pool.map(lambda j: _resize_to(j[0], j[1], img_wh), jobs))
        n = w.count
        rsplit = dfmt.random_split(n, select_fraction=select_fraction,
                                   test_fraction=test_fraction, seed=seed)
        w.write_split("random", rsplit,
                      {"select_fraction": select_fraction, "test_fraction": test_fraction,
                       "seed": seed})
        t_split = np.concatenate(split_t) if split_t else np.zeros(0, np.int64)
        tsplit = dfmt.time_block_split(t_split, pattern)
        w.write_split("time_block", tsplit, pattern.to_dict())
        for kind, sp in (("time_block", tsplit), ("random", rsplit)):
            summary.warnings.extend(dfmt.empty_roles(kind, sp))
        if n_right and not (isinstance(baseline, (int, float)) and math.isfinite(baseline)
                            and baseline > 0):
            summary.warnings.append(f"{n_right} right-eye frames carried but the session "
                                    "records no stereo baseline_m; the manifest has no stereo")
        if n_right and n_right < n:
            summary.warnings.append(f"right eye for {n_right} of {n} frames only")
        if bad_right:
            summary.warnings.append(f"{bad_right} right-eye frames left out: unreadable, cut "
                                    "off or not the left eye's size")
        w.close()
        t_all = np.concatenate(all_t)
        summary.kept = n
        summary.span_s = float(sum((t[-1] - t[0]) / 1e9 for t in all_t if t.size))
        summary.sessions = [p[1] for p in plans]
        first = plans[0]
        cam = dict(first[0].camera)
        fr0 = first[0].frames
        manifest = {
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "software": {"youbotloc": __version__},
            "image": {"width": int(img_wh[0]), "height": int(img_wh[1]),
                      "resized": image_size is not None},
            "camera": {"mode": cam.get("mode"), "eye": cam.get("eye", "left"),
                       "width": cam.get("width") or (int(fr0["width"][0]) if fr0["width"].size
                                                      else None),
                       "height": cam.get("height") or (int(fr0["height"][0])
                                                        if fr0["height"].size else None),
                       "fps": cam.get("fps"), "calibration": cam.get("calibration"),
                       "frame_source": frame_source(first[0])},
            "label_source": label_source,
            "label_frame": summary.label_frame,
            "external": None if external is None else {
                "path": str(external.path), "format": external.format, "topic": external.topic,
                "clock": external.clock, "time_offset_s": external.time_offset_s,
                "frame": external.frame},
            "arm_viewing_pose": first[7],
            "camera_in_base": None if first[6] is None else np.round(first[6], 9).tolist(),
            "time_correction": summary.time_correction,
            "tolerance_s": tolerance_s,
            "windows": [{"start_s": wd.start_s, "end_s": None if math.isinf(wd.end_s)
                         else wd.end_s, "keep": wd.keep} for wd in windows],
            "sessions": [{
                "name": sname, "path": str(sess.path.resolve()), "state": sess.state,
                "frames": int(sess.frames["t_ns"].size), "kept": int(ok.sum()),
                "arm_viewing_pose": q, "frame_source": frame_source(sess),
                "camera_in_base": None if t_bc is None else np.round(t_bc, 9).tolist(),
                "frames_csv_sha256": file_sha256(sess.path / "frames.csv"),
                "session_json_sha256": (file_sha256(sess.path / "session.json")
                                        if (sess.path / "session.json").is_file() else None),
            } for sess, sname, ok, _x, _y, _yaw, t_bc, q, _f, _b in plans],
            "counts": {"frames": summary.total, "kept": n, "rejected": reasons_total},
            "span_s": summary.span_s,
            "t_ns_range": [int(t_all.min()), int(t_all.max())],
            "labels_sha256": file_sha256(tmp / dfmt.LABELS_FILE),
            "warnings": summary.warnings,
        }
        if intrinsics is not None:
            manifest["intrinsics"] = {k_: round(float(v), 9) for k_, v in intrinsics.items()}
        if n_right and isinstance(baseline, (int, float)) and math.isfinite(baseline) \
                and baseline > 0:
            manifest["stereo"] = {"dir": dfmt.RIGHT_DIR, "baseline_m": float(baseline)}
        if plot:
            xs = np.concatenate([a for a, _ in all_xy])
            ys = np.concatenate([b for _, b in all_xy])
            plot_trajectory(tmp / "trajectory.png", t_all, xs, ys,
                            title=f"{out.name}: {n} frames, "
                                  f"{label_source} labels ({summary.label_frame})")
            manifest["plot"] = "trajectory.png"
            summary.plot = out / "trajectory.png"
        w.write_manifest(manifest)
    summary.seconds = time.monotonic() - t_start
    return summary
