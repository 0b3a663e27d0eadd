"""``youbotloc dataset build``: sessions in, a labelled dataset (:mod:`.format`) out.

:func:`build_dataset` runs named steps, each with its inputs and outputs typed:

1. :func:`~.labelling.resolve_label_source`: the label source (``auto`` picks one);
2. :func:`~.labelling.label_sessions` (:mod:`.labelling`): a
   :class:`~.labelling.SessionLabels` per session: the labels of its frames, which are kept
   and why the others are not;
3. :func:`summarise_labels`: the :class:`BuildSummary`, refusing a build that keeps nothing;
4. :func:`camera_facts`: the stored image size, intrinsics and stereo baseline;
5. :func:`write_frames` and :func:`resize_frames`: the label rows and the images;
6. :func:`~youbotloc.dataset.format.write_splits`: the time-block and random splits;
7. :func:`build_manifest`: the manifest, written by the dataset writer with the keys every
   dataset has.

The settings are the ``dataset_build`` section (:class:`~youbotloc.config.DatasetBuildConfig`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.dataset import DatasetBuildConfig, split_changes
from youbotloc.config.parse import replace_given
from youbotloc.dataset import format as dfmt
from youbotloc.dataset.labelling import (  # the labelling steps, named here for older callers
    IMAGE_REASONS,
    MAX_ABS_LABEL_M,
    SessionLabels,
    Window,
    camera_poses_2d,
    frame_problems,
    kept_frames,
    label_session,
    label_sessions,
    reject_counts,
    resolve_label_source,
)
from youbotloc.dataset.labels import ExternalLabels, frame_source
from youbotloc.dataset.plot import can_plot, plot_trajectory
from youbotloc.errors import DatasetError, ImageError, UsageError
from youbotloc.files import file_sha256
from youbotloc.geometry import planar_to_matrix
from youbotloc.images import encode_image, probe_image, read_image
from youbotloc.record.session import Session
from youbotloc.types import parse_size

__all__ = ["IMAGE_REASONS", "MAX_ABS_LABEL_M", "BuildSummary", "CameraFacts", "FramesWritten",
           "SessionLabels", "Window", "build_dataset", "build_manifest", "build_settings",
           "camera_facts", "camera_poses_2d", "frame_problems", "kept_frames", "label_session",
           "label_sessions", "parse_image_size", "resize_frames", "resolve_label_source",
           "scale_intrinsics", "session_intrinsics", "split_times", "summarise_labels",
           "write_frames"]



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


def _resize_to(src: Path, dst: Path, size: tuple[int, int]) -> None:
    import cv2
    img = read_image(src)
    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(encode_image(small, "png" if dst.suffix == ".png" else "jpeg", 95))


def parse_image_size(text: str) -> tuple[int, int]:
    """``--image-size WIDTHxHEIGHT`` (``336x188``) to ``(width, height)``."""
    return parse_size(text, what="--image-size", min_side=8)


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


# -- the steps -----------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraFacts:
    """What the manifest says about the camera (:func:`camera_facts`)."""

    source_size: tuple[int, int] | None  # the sessions' frame size (None: none recorded)
    size: tuple[int, int]                # as stored ((0, 0): unknown)
    resized: bool
    intrinsics: dict[str, float] | None  # at the stored size
    baseline_m: float | None             # the stereo baseline, when positive and finite


@dataclass
class FramesWritten:
    """What :func:`write_frames` placed in the dataset."""

    times: list[np.ndarray] = field(default_factory=list)  # kept t_ns, per session
    xy: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # kept x, y
    resize_jobs: list[tuple[Path, Path]] = field(default_factory=list)  # (source, stored)
    right: int = 0      # frames carried with their right eye
    bad_right: int = 0  # right eyes left out (unreadable, cut off, not the left eye's size)


def build_settings(config: DatasetBuildConfig | None, *, label_source: str | None = None,
                   to_camera: bool | None = None, image_size: tuple[int, int] | None = None,
                   tolerance_s: float | None = None, time_correction: bool | None = None,
                   select_fraction: float | None = None, test_fraction: float | None = None,
                   seed: int | None = None,
                   split_pattern: dfmt.BlockPattern | str | None = None,
                   plot: bool | None = None, workers: int | None = None) -> DatasetBuildConfig:
    """The ``dataset_build`` settings: ``config`` (default: the section's defaults) with the
    keyword arguments of :func:`build_dataset` that are given set over it, all checked."""
    cfg = config or DatasetBuildConfig()
    split = replace_given(cfg.split, **split_changes(split_pattern), seed=seed,
                          select_fraction=select_fraction, test_fraction=test_fraction)
    return replace_given(
        cfg, label_source=label_source, tolerance_s=tolerance_s, plot=plot, workers=workers,
        time_correction=time_correction, base_frame=None if to_camera is None else not to_camera,
        image_size=None if image_size is None else f"{image_size[0]}x{image_size[1]}",
        split=split)


def summarise_labels(out: Path, source: str, labelled: list[SessionLabels]) -> BuildSummary:
    """Step 3: the summary of what was labelled; refuses a build that keeps no frame or whose
    sessions locate different frames (base and camera)."""
    summary = BuildSummary(out=out, label_source=source)
    rejected = reject_counts()
    for lab in labelled:
        summary.total += int(lab.session.frames["t_ns"].size)
        if not lab.session.finished:
            summary.unfinished.append(lab.session.name)
        for k, v in lab.rejected.items():
            rejected[k] += v
        summary.label_gaps += lab.label_gaps
        summary.max_label_gap_s = max(summary.max_label_gap_s, lab.max_label_gap_s)
        summary.warnings.extend(lab.warnings)
        summary.label_frame = lab.frame
        summary.time_correction.append({"session": lab.name, **lab.correction})
    summary.rejected = rejected
    if sum(int(lab.keep.sum()) for lab in labelled) == 0:
        raise DatasetError(f"no frame could be labelled ({summary.total} frames; rejected: "
                           + ", ".join(f"{k} {v}" for k, v in rejected.items() if v)
                           + "); check --labels, --tolerance-s and --keep")
    if len({lab.frame for lab in labelled}) > 1:
        raise DatasetError("sessions give labels in different frames (base and camera)")
    return summary


def camera_facts(labelled: list[SessionLabels], image_size: tuple[int, int] | None
                 ) -> CameraFacts:
    """Step 4: the stored image size (given, or the sessions', which must agree), the
    intrinsics scaled to it and the stereo baseline, from the first session."""
    sizes = set()
    for lab in labelled:
        fr = lab.session.frames
        if fr["width"].size:
            sizes.add((int(fr["width"][0]), int(fr["height"][0])))
    if image_size is None and len(sizes) > 1:
        raise DatasetError(f"sessions have different image sizes {sorted(sizes)}; pass "
                           "--image-size WxH")
    src_wh = sizes.pop() if len(sizes) == 1 else None
    img_wh = image_size or src_wh or (0, 0)
    first = labelled[0].session
    kin = session_intrinsics(first)
    intrinsics = None
    if kin is not None:
        k, k_wh = kin
        k_wh = k_wh or src_wh
        if k_wh and img_wh != (0, 0) and k_wh != img_wh:
            intrinsics = scale_intrinsics(k, k_wh, img_wh)
        else:
            intrinsics = dict(zip(("fx", "fy", "cx", "cy"), k))
    stereo = first.camera.get("stereo")
    b = stereo.get("baseline_m") if isinstance(stereo, dict) else None
    baseline = float(b) if isinstance(b, (int, float)) and math.isfinite(b) and b > 0 else None
    return CameraFacts(src_wh, img_wh, image_size is not None, intrinsics, baseline)


def write_frames(w: dfmt.DatasetWriter, root: Path, labelled: list[SessionLabels],
                 resize: bool) -> FramesWritten:
    """Step 5: a label row per kept frame, its image (and right eye) linked into the dataset,
    or with ``resize`` a job to store it resized (:func:`resize_frames`)."""
    done = FramesWritten()
    for lab in labelled:
        idx = lab.rows
        for i in idx:
            _write_frame(w, root, lab, int(i), resize, done)
        done.times.append(lab.session.frames["t_ns"][idx])
        done.xy.append((lab.x[idx], lab.y[idx]))
    return done


def _write_frame(w: dfmt.DatasetWriter, root: Path, lab: SessionLabels, i: int, resize: bool,
                 done: FramesWritten) -> None:
    fr, sess = lab.session.frames, lab.session
    fname = Path(str(fr["file"][i])).name
    src = sess.path / str(fr["file"][i])
    name = f"{lab.name}/{fname}"
    right_src = sess.path / dfmt.RIGHT_DIR / fname
    right_rel = ""
    has_right = right_src.exists()
    if has_right and not _right_ok(right_src, (int(fr["width"][i]), int(fr["height"][i]))):
        done.bad_right += 1  # the frame is kept without its right eye
        has_right = False
    if not resize:
        rel = w.add_image(src, name)
        if has_right:
            right_rel = w.add_image(right_src, name, folder=dfmt.RIGHT_DIR)
    else:
        rel = f"{dfmt.IMAGES_DIR}/{name}"
        done.resize_jobs.append((src, root / rel))
        if has_right:
            right_rel = f"{dfmt.RIGHT_DIR}/{name}"
            done.resize_jobs.append((right_src, root / right_rel))
    done.right += bool(right_rel)
    t_map = None
    if lab.base_poses is not None and lab.t_base_cam is not None:
        bx, by, byaw = lab.base_poses
        t_map = planar_to_matrix(float(bx[i]), float(by[i]), float(byaw[i])) @ lab.t_base_cam
    geo = (dfmt.FrameGeometry(right=right_rel, t_map_cam=t_map)
           if (right_rel or t_map is not None) else None)
    w.add(dfmt.LabelRow(rel, int(fr["t_ns"][i]), float(lab.x[i]), float(lab.y[i]),
                        math.degrees(float(lab.yaw[i])), lab.name, int(fr["seq"][i])), geo)


def resize_frames(jobs: list[tuple[Path, Path]], size: tuple[int, int], workers: int) -> None:
    """Store each ``(source, stored)`` image resized to ``size``, on ``workers`` threads."""
    if jobs:
        with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
            list(pool.map(lambda j: _resize_to(j[0], j[1], size), jobs))


def split_times(times: list[np.ndarray], pattern: dfmt.BlockPattern) -> np.ndarray:
    """The times the time-block split cuts, one session after another: each session starts
    a new period of the pattern (so no block straddles two sessions)."""
    out: list[np.ndarray] = []
    offset = 0
    for t_k in times:
        if t_k.size:
            st = t_k - t_k[0] + offset
            out.append(st)
            period_ns = int(pattern.period * 1e9) if pattern.unit == "s" else 1
            offset = (int(st[-1]) // period_ns + 1) * period_ns
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def frame_warnings(done: FramesWritten, n: int, camera: CameraFacts) -> list[str]:
    """What the summary and the manifest warn about the right eyes carried."""
    out = []
    if done.right and camera.baseline_m is None:
        out.append(f"{done.right} right-eye frames carried but the session records no stereo "
                   "baseline_m; the manifest has no stereo")
    if done.right and done.right < n:
        out.append(f"right eye for {done.right} of {n} frames only")
    if done.bad_right:
        out.append(f"{done.bad_right} right-eye frames left out: unreadable, cut off or not "
                   "the left eye's size")
    return out


def build_manifest(summary: BuildSummary, labelled: list[SessionLabels], camera: CameraFacts,
                   cfg: DatasetBuildConfig, external: ExternalLabels | None,
                   windows: Sequence[Window], done: FramesWritten) -> dict[str, Any]:
    """Step 7: what this build knows for ``manifest.json`` (the keys every dataset has are
    the writer's: :meth:`~youbotloc.dataset.format.DatasetWriter.write_manifest`)."""
    first = labelled[0]
    cam, fr0 = dict(first.session.camera), first.session.frames
    t_all = np.concatenate(done.times)
    manifest: dict[str, Any] = {
        "image": {"width": int(camera.size[0]), "height": int(camera.size[1]),
                  "resized": camera.resized},
        "camera": {"mode": cam.get("mode"), "eye": cam.get("eye", "left"),
                   "width": cam.get("width") or (int(fr0["width"][0]) if fr0["width"].size
                                                  else None),
                   "height": cam.get("height") or (int(fr0["height"][0])
                                                    if fr0["height"].size else None),
                   "fps": cam.get("fps"), "calibration": cam.get("calibration"),
                   "frame_source": frame_source(first.session)},
        "label_source": summary.label_source,
        "label_frame": summary.label_frame,
        "external": None if external is None else {
            "path": str(external.path), "format": external.format, "topic": external.topic,
            "clock": external.clock, "time_offset_s": external.time_offset_s,
            "frame": external.frame},
        "arm_viewing_pose": first.arm_q,
        "camera_in_base": None if first.t_base_cam is None else np.round(
            first.t_base_cam, 9).tolist(),
        "time_correction": summary.time_correction,
        "tolerance_s": cfg.tolerance_s,
        "windows": [{"start_s": wd.start_s, "end_s": None if math.isinf(wd.end_s)
                     else wd.end_s, "keep": wd.keep} for wd in windows],
        "sessions": [_session_entry(lab) for lab in labelled],
        "counts": {"frames": summary.total, "kept": summary.kept, "rejected": summary.rejected},
        "span_s": summary.span_s,
        "t_ns_range": [int(t_all.min()), int(t_all.max())],
        "warnings": summary.warnings,
    }
    if camera.intrinsics is not None:
        manifest["intrinsics"] = {k: round(float(v), 9) for k, v in camera.intrinsics.items()}
    if done.right and camera.baseline_m is not None:
        manifest["stereo"] = {"dir": dfmt.RIGHT_DIR, "baseline_m": camera.baseline_m}
    return manifest


def _session_entry(lab: SessionLabels) -> dict[str, Any]:
    sess = lab.session
    meta = sess.path / "session.json"
    return {"name": lab.name, "path": str(sess.path.resolve()), "state": sess.state,
            "frames": int(sess.frames["t_ns"].size), "kept": int(lab.keep.sum()),
            "arm_viewing_pose": lab.arm_q, "frame_source": frame_source(sess),
            "camera_in_base": None if lab.t_base_cam is None else np.round(
                lab.t_base_cam, 9).tolist(),
            "frames_csv_sha256": file_sha256(sess.path / "frames.csv"),
            "session_json_sha256": file_sha256(meta) if meta.is_file() else None}


def _plot(tmp: Path, out: Path, done: FramesWritten, summary: BuildSummary, count: int) -> str:
    """The trajectory plot of the kept frames into the staged dataset; its file name."""
    plot_trajectory(tmp / "trajectory.png", np.concatenate(done.times),
                    np.concatenate([a for a, _ in done.xy]),
                    np.concatenate([b for _, b in done.xy]),
                    title=f"{out.name}: {count} frames, "
                          f"{summary.label_source} labels ({summary.label_frame})")
    summary.plot = out / "trajectory.png"
    return "trajectory.png"


def build_dataset(sessions: Sequence[str | Path], out: str | Path,
                  config: DatasetBuildConfig | None = None, *,
                  external: ExternalLabels | None = None,
                  windows: Sequence[Window] | None = None, overwrite: bool = False,
                  clock_outlier_sigma: float | None = None,
                  label_source: str | None = None, to_camera: bool | None = None,
                  image_size: tuple[int, int] | None = None, tolerance_s: float | None = None,
                  time_correction: bool | None = None, select_fraction: float | None = None,
                  test_fraction: float | None = None, seed: int | None = None,
                  split_pattern: dfmt.BlockPattern | str | None = None,
                  plot: bool | None = None, workers: int | None = None) -> BuildSummary:
    """Build a dataset folder from one or more sessions.

    The dataset is written into a temporary sibling of ``out`` and renamed at the end, so a
    failed build leaves nothing half-written. The steps: the label source
    (:func:`resolve_label_source`), the labels of each session (:func:`label_sessions`),
    the summary (:func:`summarise_labels`), the camera facts (:func:`camera_facts`), the
    frames (:func:`write_frames`, :func:`resize_frames`), the splits
    (:func:`~youbotloc.dataset.format.write_splits`)
    and the manifest (:func:`build_manifest`).

    Args:
        sessions: session folders (an unfinished one is used as far as it was written).
        out: the dataset folder (refused if not empty unless ``overwrite``).
        config: the ``dataset_build`` settings (label source, tolerance, time correction,
            image size, split, plot...; default: the section's defaults). The keyword
            arguments ``label_source`` ... ``workers``, when given, are set over it
            (:func:`build_settings`; ``to_camera`` is ``not base_frame``, ``image_size`` a
            ``(width, height)``, ``split_pattern`` a pattern or its text).
        external: the pose log for the ``external`` label source.
        windows: time windows (seconds since each session's first frame) to keep or drop.
        overwrite: allow writing into a non-empty ``out``.
        clock_outlier_sigma: the refitted clock model's outlier gate (``timesync.outlier_sigma``;
            default that key's default).

    Raises:
        DatasetError: no usable session, unreadable labels, or nothing kept.
        SessionError: a session folder is missing or corrupt.
        ConfigError: a setting out of its range.
    """
    t_start = time.monotonic()
    cfg = build_settings(config, label_source=label_source, to_camera=to_camera,
                         image_size=image_size, tolerance_s=tolerance_s,
                         time_correction=time_correction, select_fraction=select_fraction,
                         test_fraction=test_fraction, seed=seed, split_pattern=split_pattern,
                         plot=plot, workers=workers)
    if not sessions:
        raise UsageError("dataset build needs at least one session")
    plotting = cfg.plot and can_plot("the trajectory plot")  # before any work
    windows = list(windows or [])
    opened = [Session.open(p, clock_outlier_sigma=clock_outlier_sigma) for p in sessions]
    out = Path(out)
    dfmt.check_out(out, overwrite=overwrite)
    source = resolve_label_source(cfg.label_source, opened, external)
    external = external if source == "external" else None
    labelled = label_sessions(opened, source, external, cfg, windows)
    summary = summarise_labels(out, source, labelled)
    camera = camera_facts(labelled, cfg.size)
    with dfmt.staged_dataset(out, overwrite=overwrite) as tmp, \
            dfmt.DatasetWriter(tmp, overwrite=True) as w:
        done = write_frames(w, tmp, labelled, resize=camera.resized)
        resize_frames(done.resize_jobs, camera.size, cfg.workers)
        splits = dfmt.write_splits(w, split_times(done.times, cfg.split.block_pattern()),
                                   cfg.split)
        for kind, sp in splits.items():
            summary.warnings.extend(dfmt.empty_roles(kind, sp))
        summary.warnings.extend(frame_warnings(done, w.count, camera))
        summary.kept = w.count
        summary.span_s = float(sum((t[-1] - t[0]) / 1e9 for t in done.times if t.size))
        summary.sessions = [lab.name for lab in labelled]
        manifest = build_manifest(summary, labelled, camera, cfg, external, windows, done)
        w.close()
        if plotting:
            manifest["plot"] = _plot(tmp, out, done, summary, w.count)
        w.write_manifest(manifest)
    summary.seconds = time.monotonic() - t_start
    return summary
