"""``youbotloc dataset import``: image sequences with poses (and depth) straight to a dataset.

No session and no simulated device is involved. Inputs:

* an image folder (or glob, with ``pattern`` so depth PNGs in the same folder are not taken as
  colour frames) plus a pose log: a planar CSV (the external-label reader of
  :mod:`youbotloc.dataset.labels`), a TUM trajectory (``timestamp tx ty tz qx qy qz qw``) or a
  folder of per-frame 4x4 camera-to-world matrices matched by file stem;
* the TUM RGB-D layout (``rgb.txt``, ``depth.txt``, ``groundtruth.txt``).

Frame times come from the lists (TUM), the file stems (numbers: seconds, or integer ns when
longer than 13 digits) or ``fps`` (frame ``i`` at ``i / fps`` s in name order); they are stored
as int64 ns on the source's own clock. Frames are matched to the nearest pose within
``max_dt_s`` (a sparse log may serve several frames) and to depth images within ``max_dt_s``
greedily by smallest difference, each used once (TUM's ``associate.py``). 6-DoF poses
``T_src_cam`` (camera optical frame to the source's world) are rotated so that the given "up"
direction becomes +z (:func:`youbotloc.geometry.gravity_alignment`) and projected to planar x,
y, yaw with :func:`youbotloc.geometry.camera_planar`; the full ``T_map_cam`` goes in
``geometry.csv``. Frames and depth images are hard-linked or copied byte for byte, never
re-encoded. Every frame not kept is counted by reason.

:func:`import_dataset` runs named steps with typed records: :func:`read_sources` (an
:class:`ImportSources`), :func:`match_frames` (a :class:`FrameMatches`), :func:`write_frames`,
:func:`~youbotloc.dataset.format.write_splits` and :func:`import_manifest`. The option parsers
and file readers are in :mod:`.inputs`; the settings are the ``dataset_import`` section
(:class:`~youbotloc.config.ImportConfig`).
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.dataset import ImportConfig, split_changes
from youbotloc.config.parse import replace_given
from youbotloc.dataset import format as dfmt
from youbotloc.dataset.inputs import (  # the option parsers, named here for older callers
    IMAGE_SUFFIXES,
    associate,
    common_size,
    depth_problem,
    frame_times,
    image_kind,
    list_images,
    parse_distortion,
    parse_gravity,
    parse_intrinsics,
    parse_transform,
    parse_up,
    read_file_list,
    read_matrix,
    stem_time_ns,
)
from youbotloc.dataset.labels import (
    read_pose_csv,
    read_tum_poses,
    rotation_from_quaternion,
)
from youbotloc.dataset.plot import can_plot, plot_trajectory
from youbotloc.errors import DatasetError, UsageError
from youbotloc.geometry import camera_planar, gravity_alignment, is_rigid

__all__ = ["IMAGE_SUFFIXES", "POSE_FORMATS", "TUM_DEPTH_SCALE_M", "FrameMatches",
           "ImportSources", "ImportSummary", "associate", "import_dataset", "import_manifest",
           "import_settings", "list_images", "match_frames", "parse_distortion",
           "parse_gravity", "parse_intrinsics", "parse_transform", "parse_up", "read_file_list",
           "read_matrix", "read_sources", "stem_time_ns", "write_frames"]

log = logging.getLogger(__name__)

POSE_FORMATS = ("auto", "csv", "tum", "matrices")
TUM_DEPTH_SCALE_M = 1.0 / 5000.0
#: the largest position (m) taken as a real pose; farther is a corrupt record
MAX_ABS_POSITION_M = 1.0e4

# -- the import --------------------------------------------------------------------------
@dataclass
class ImportSummary:
    """What :func:`import_dataset` did."""

    out: Path
    source_format: str = ""
    label_frame: str = "camera"
    total: int = 0
    kept: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    depth: dict[str, int] = field(default_factory=dict)
    span_s: float = 0.0
    warnings: list[str] = field(default_factory=list)
    splits: dict[str, dict[str, int]] = field(default_factory=dict)

    def format(self) -> str:
        lines = [f"dataset {self.out}: {self.kept} of {self.total} frames imported "
                 f"({self.source_format} poses, {self.label_frame} frame)"]
        for reason, n in sorted(self.rejected.items()):
            if n:
                lines.append(f"  rejected {n:7d}  {reason}")
        for what, n in sorted(self.depth.items()):
            if n:
                lines.append(f"  depth    {n:7d}  {what}")
        lines.append(f"  time span {self.span_s:.1f} s")
        for kind, c in self.splits.items():
            lines.append(f"  split {kind}: train {c['train']}, select {c['select']}, "
                         f"test {c['test']}")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


@dataclass
class _Poses:
    t_ns: np.ndarray
    t_map_cam: np.ndarray | None  # (n, 4, 4) in the map frame, or None for planar input
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    bad: np.ndarray               # reason string per pose ("" = ok)


def _planar_poses(t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> _Poses:
    bad = np.full(t.size, "", dtype=object)
    fin = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
    bad[~fin] = "non_finite_pose"
    with np.errstate(invalid="ignore"):
        far = fin & ((np.abs(x) > MAX_ABS_POSITION_M) | (np.abs(y) > MAX_ABS_POSITION_M))
    bad[far] = "absurd_pose"
    return _Poses(t, None, x, y, yaw, bad)


def _six_dof_poses(t: np.ndarray, t_src_cam: np.ndarray, r_map_src: np.ndarray) -> _Poses:
    n = t.size
    bad = np.full(n, "", dtype=object)
    fin = np.all(np.isfinite(t_src_cam.reshape(n, -1)), axis=1)
    bad[~fin] = "non_finite_pose"
    r = np.where(fin[:, None, None], t_src_cam[:, :3, :3], np.eye(3))
    ortho = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad[fin & ((ortho > 1e-3) | (det < 0))] = "not_a_rotation"
    pos = np.where(fin[:, None], t_src_cam[:, :3, 3], 0.0)
    bad[fin & (np.abs(pos).max(axis=1) > MAX_ABS_POSITION_M)] = "absurd_pose"
    align = np.eye(4)
    align[:3, :3] = r_map_src
    t_map = np.einsum("ij,njk->nik", align, t_src_cam)
    xs, ys, yaws = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for i in np.flatnonzero(bad == ""):
        p = camera_planar(t_map[i])
        xs[i], ys[i], yaws[i] = p.x, p.y, p.yaw
    return _Poses(t, t_map, xs, ys, yaws, bad)


def _tum_matrices(path: Path) -> tuple[np.ndarray, np.ndarray]:
    t, xyz, q = read_tum_poses(path)
    m = np.tile(np.eye(4), (t.size, 1, 1))
    m[:, :3, :3] = rotation_from_quaternion(q)
    m[:, :3, 3] = xyz
    return t, m


@dataclass
class ImportSources:
    """What the inputs hold (:func:`read_sources`): the frames with their times, the poses,
    the depth images, and what to record of where they came from."""

    files: list[Path]
    frame_t: np.ndarray            # int64 ns on the source's own clock, one per file
    poses: _Poses
    format: str                    # csv, tum, matrices or tum_rgbd
    clock: str                     # what the times are, in words (the manifest's ``clock``)
    source: dict[str, Any]         # the manifest's ``source`` (besides kind and format)
    depth_files: list[Path] = field(default_factory=list)
    depth_t: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    depth_scale_m: float | None = None


@dataclass
class FrameMatches:
    """Which frames are kept, each with its pose and depth image (:func:`match_frames`)."""

    keep: np.ndarray               # the kept frames' indices, in time order
    pose: np.ndarray               # per frame: its row in the poses (-1: none)
    depth: np.ndarray              # per frame: its depth image (-1: none)
    size: tuple[int, int]          # the frames' (width, height)
    rejected: dict[str, int]       # frames not kept, by reason
    warnings: list[str]


#: every reason a frame is not imported (the summary lists them all)
REJECT_REASONS = ("no_pose", "non_finite_pose", "absurd_pose", "not_a_rotation",
                  "no_matrix_file", "bad_matrix", "unreadable_image", "truncated_image",
                  "image_too_large", "image_16bit", "size_mismatch", "duplicate_time")
#: what became of each kept frame's depth image
DEPTH_OUTCOMES = ("with_depth", "without_depth", "depth_unreadable", "depth_not_16bit",
                  "depth_size_mismatch")


def import_settings(config: ImportConfig | None, *, pose_format: str | None = None,
                    depth_scale_m: float | None = None, fps: float | None = None,
                    max_dt_s: float | None = None, labels_frame: str | None = None,
                    split_pattern: dfmt.BlockPattern | str | None = None,
                    select_fraction: float | None = None, test_fraction: float | None = None,
                    seed: int | None = None, plot: bool | None = None) -> ImportConfig:
    """The ``dataset_import`` settings: ``config`` (default: the section's defaults) with the
    keyword arguments of :func:`import_dataset` that are given set over it, all checked."""
    cfg = config or ImportConfig()
    split = replace_given(cfg.split, **split_changes(split_pattern), seed=seed,
                          select_fraction=select_fraction, test_fraction=test_fraction)
    cfg = replace_given(cfg, poses_format=pose_format, depth_scale_m=depth_scale_m, fps=fps,
                        max_dt_s=max_dt_s, labels_frame=labels_frame, plot=plot, split=split)
    if cfg.poses_format not in POSE_FORMATS:
        raise UsageError(f"--poses-format {cfg.poses_format!r}: one of "
                         f"{', '.join(POSE_FORMATS)}")
    if cfg.labels_frame not in ("camera", "base"):
        raise UsageError(f"--labels-frame must be camera or base, got {cfg.labels_frame!r}")
    return cfg


def _check_camera(intrinsics: tuple[float, float, float, float] | None,
                  distortion: tuple[float, ...] | None,
                  t_color_depth: np.ndarray | None) -> None:
    if distortion is not None and intrinsics is None:
        raise UsageError("--distortion needs --intrinsics (the coefficients belong to a K)")
    if distortion is not None and len(distortion) not in dfmt.DISTORTION_LENGTHS:
        raise UsageError(f"distortion: 4, 5, 8, 12 or 14 coefficients, got {len(distortion)}")
    if t_color_depth is not None and not is_rigid(np.asarray(t_color_depth, np.float64)):
        raise UsageError("depth-to-colour transform: not a rigid 4x4 transform")


def _principal_point_warning(intrinsics: tuple[float, float, float, float] | None,
                             size: tuple[int, int]) -> list[str]:
    if intrinsics is None:
        return []
    _fx, _fy, cx, cy = intrinsics
    if 0 <= cx <= size[0] and 0 <= cy <= size[1]:
        return []
    return [f"intrinsics principal point ({cx:g}, {cy:g}) lies outside the {size[0]}x{size[1]} "
            "image"]


def read_sources(cfg: ImportConfig, r_map_src: np.ndarray, *, images: str | Path | None,
                 pattern: str | None, poses: str | Path | None,
                 tum_rgbd: str | Path | None, depth: str | Path | None,
                 depth_pattern: str | None, up_given: bool) -> ImportSources:
    """Step 1: the frames, their times, the pose log and the depth list, from a TUM RGB-D
    folder or from a folder (or glob) of frames with a pose log."""
    if tum_rgbd is not None:
        if images is not None or poses is not None:
            raise UsageError("--tum-rgbd reads rgb.txt and groundtruth.txt; do not also give "
                             "images or --poses")
        return _tum_sources(Path(tum_rgbd), cfg, r_map_src)
    if images is None or poses is None:
        raise UsageError("dataset import needs --tum-rgbd DIR, or IMAGES with --poses FILE")
    src = _folder_sources(images, pattern, Path(poses), cfg, r_map_src, up_given)
    if depth is not None:
        src.depth_files = list_images(depth, depth_pattern or "*.png")
        src.depth_t = frame_times(src.depth_files, cfg.fps, "depth image")
        if src.depth_scale_m is None:
            raise UsageError("--depth needs --depth-scale-m (metres per depth unit, e.g. "
                             "0.001 for millimetres, 0.0002 for TUM)")
    src.source = {"images": str(images), "pattern": pattern,
                  "poses": str(Path(poses).resolve()),
                  "depth": None if depth is None else str(depth),
                  "depth_pattern": depth_pattern}
    return src


def _tum_sources(root: Path, cfg: ImportConfig, r_map_src: np.ndarray) -> ImportSources:
    for name in ("rgb.txt", "groundtruth.txt"):
        if not (root / name).is_file():
            raise DatasetError(f"{root}: no {name} (not a TUM RGB-D sequence folder)")
    rgb = read_file_list(root / "rgb.txt")
    if not rgb:
        raise DatasetError(f"{root / 'rgb.txt'}: no frames")
    dl = read_file_list(root / "depth.txt") if (root / "depth.txt").is_file() else []
    pt, pm = _tum_matrices(root / "groundtruth.txt")
    return ImportSources(
        files=[root / rel for _, rel in rgb], frame_t=np.asarray([t for t, _ in rgb], np.int64),
        poses=_six_dof_poses(pt, pm, r_map_src), format="tum_rgbd",
        clock="tum: rgb.txt / groundtruth.txt timestamps (Unix time of the recording)",
        source={"tum_rgbd": str(root.resolve())},
        depth_files=[root / rel for _, rel in dl],
        depth_t=np.asarray([t for t, _ in dl], np.int64),
        depth_scale_m=TUM_DEPTH_SCALE_M if cfg.depth_scale_m is None else cfg.depth_scale_m)


def _folder_sources(images: str | Path, pattern: str | None, ppath: Path, cfg: ImportConfig,
                    r_map_src: np.ndarray, up_given: bool) -> ImportSources:
    files = list_images(images, pattern)
    if not ppath.exists():
        raise DatasetError(f"{ppath}: no such pose file or folder")
    fmt_name = cfg.poses_format
    if fmt_name == "auto":
        fmt_name = ("matrices" if ppath.is_dir() else
                    "csv" if ppath.suffix.lower() == ".csv" else "tum")
    if fmt_name == "matrices":
        if not ppath.is_dir():
            raise UsageError(f"--poses {ppath}: per-frame matrices need a folder")
        by_stem: dict[str, Path] = {}
        for q in sorted(ppath.iterdir()):
            if q.is_file() and q.suffix.lower() in (".txt", ".csv", ".mat4", ""):
                by_stem.setdefault(q.stem, q)
        frame_t = frame_times(files, cfg.fps, "frame")
        pose_set = _matrix_poses(files, frame_t, by_stem, r_map_src)
    else:
        frame_t = frame_times(files, cfg.fps, "frame")
        if fmt_name == "csv":
            if up_given:
                raise UsageError("--up/--gravity apply to 6-DoF poses (TUM, matrices), "
                                 "not to a planar CSV")
            pose_set = _planar_poses(*read_pose_csv(ppath))
        else:
            pt, pm = _tum_matrices(ppath)
            pose_set = _six_dof_poses(pt, pm, r_map_src)
    clock = ("frame order at --fps (no source clock)" if cfg.fps is not None
             else "file-name timestamps (the source's clock)")
    return ImportSources(files=files, frame_t=frame_t, poses=pose_set, format=fmt_name,
                         clock=clock, source={}, depth_scale_m=cfg.depth_scale_m)


def label_frame(fmt_name: str, labels_frame: str) -> str:
    """What the labels locate: a planar CSV's ``labels_frame``; 6-DoF poses, the camera."""
    if fmt_name != "csv" and labels_frame != "camera":
        raise UsageError("6-DoF camera poses locate the camera; --labels-frame base applies "
                         "to a planar CSV only")
    return labels_frame if fmt_name == "csv" else "camera"


def match_frames(src: ImportSources, max_dt_ns: int) -> FrameMatches:
    """Step 2: each frame's header checked (size, bit depth, whole; never the pixels, never
    re-encoded), then the frames matched to their poses (matrices by stem) and depth images
    by time; every frame not kept is counted under the first reason that stops it."""
    names = [f.name for f in src.files]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"two frames named {dup}; import one folder at a time")
    n = len(src.files)
    rejected = dict.fromkeys(REJECT_REASONS, 0)
    with ThreadPoolExecutor(max_workers=4) as pool:
        shapes = list(pool.map(image_kind, src.files))
    reason = np.full(n, "", dtype=object)
    for i, (why, _wh) in enumerate(shapes):
        reason[i] = why
    size = common_size([wh for why, wh in shapes if not why])
    for i, (why, wh) in enumerate(shapes):
        if not why and wh != size:
            reason[i] = "size_mismatch"
    ok = reason == ""
    _, first = np.unique(src.frame_t[ok], return_index=True)
    repeated = np.ones(int(ok.sum()), bool)
    repeated[first] = False
    reason[np.flatnonzero(ok)[repeated]] = "duplicate_time"
    ok = reason == ""
    pidx = np.full(n, -1, np.int64)
    if src.format == "matrices":
        pidx[ok] = np.flatnonzero(ok)
    else:
        pidx[ok] = associate(src.frame_t[ok], src.poses.t_ns, max_dt_ns, one_to_one=False)
    reason[ok & (pidx < 0)] = "no_pose"
    has = ok & (pidx >= 0)
    reason[has] = src.poses.bad[pidx[has]]
    didx = np.full(n, -1, np.int64)
    if src.depth_files:
        ok = reason == ""
        didx[ok] = associate(src.frame_t[ok], src.depth_t, max_dt_ns)
    for r in reason:
        if r:
            rejected[str(r)] = rejected.get(str(r), 0) + 1
    keep = np.flatnonzero(reason == "")
    keep = keep[np.argsort(src.frame_t[keep], kind="stable")]
    if keep.size == 0 or size is None:
        raise DatasetError(f"no frame could be imported ({n} frames; rejected: "
                           + ", ".join(f"{k} {v}" for k, v in rejected.items() if v)
                           + "); check --max-dt-s, --poses and --pattern")
    return FrameMatches(keep, pidx, didx, size, rejected, _match_warnings(rejected, size))


def _match_warnings(rejected: dict[str, int], size: tuple[int, int]) -> list[str]:
    warnings = []
    if rejected["image_16bit"]:
        warnings.append(f"{rejected['image_16bit']} 16-bit images among the colour frames "
                        "(depth maps?); pass --pattern to pick the colour frames only")
    if rejected["size_mismatch"]:
        warnings.append(f"{rejected['size_mismatch']} frames are not {size[0]}x{size[1]} like "
                        "most, and were left out")
    return warnings


def write_frames(w: dfmt.DatasetWriter, src: ImportSources, m: FrameMatches) -> dict[str, int]:
    """Step 3: a label row per kept frame, its file and its depth image linked (or copied)
    into the dataset, with the 6-DoF pose when the poses have one; returns what became of
    the depth images (:data:`DEPTH_OUTCOMES`)."""
    depth_counts = dict.fromkeys(DEPTH_OUTCOMES, 0)
    ps = src.poses
    for i in (int(k) for k in m.keep):
        rel = w.add_image(src.files[i], src.files[i].name)
        geo_depth = ""
        if src.depth_files:
            j = int(m.depth[i])
            why = depth_problem(src.depth_files[j], m.size) if j >= 0 else "without_depth"
            if why:
                depth_counts[why] += 1
            else:
                geo_depth = w.add_image(src.depth_files[j], src.depth_files[j].name,
                                        folder=dfmt.DEPTH_DIR)
                depth_counts["with_depth"] += 1
        p = int(m.pose[i])
        t_map = None if ps.t_map_cam is None else ps.t_map_cam[p]
        w.add(dfmt.LabelRow(rel, int(src.frame_t[i]), float(ps.x[p]), float(ps.y[p]),
                            math.degrees(float(ps.yaw[p])), "import", int(i)),
              dfmt.FrameGeometry(depth=geo_depth, t_map_cam=t_map)
              if (geo_depth or t_map is not None) else None)
    return depth_counts


def import_manifest(src: ImportSources, m: FrameMatches, summary: ImportSummary,
                    cfg: ImportConfig, projection: dict[str, Any],
                    intrinsics: tuple[float, float, float, float] | None,
                    distortion: tuple[float, ...] | None,
                    t_color_depth: np.ndarray | None) -> dict[str, Any]:
    """Step 5: what this import knows for ``manifest.json`` (the keys every dataset has are
    the writer's: :meth:`~youbotloc.dataset.format.DatasetWriter.write_manifest`)."""
    t_k = src.frame_t[m.keep]
    w, h = m.size
    manifest: dict[str, Any] = {
        "source": {"kind": "import", "format": src.format, **src.source},
        "image": {"width": w, "height": h, "resized": False},
        "camera": {"mode": "import", "eye": "left", "width": w, "height": h, "fps": cfg.fps,
                   "calibration": None},
        "label_source": f"import:{src.format}",
        "label_frame": summary.label_frame,
        "projection": projection,
        "association": {"max_dt_s": cfg.max_dt_s,
                        "poses": "nearest time",
                        "depth": "nearest time, greedy by smallest difference, each "
                                 "depth image used once (TUM associate.py)"},
        "clock": src.clock,
        "arm_viewing_pose": None,
        "camera_in_base": None,
        "counts": {"frames": summary.total, "kept": summary.kept, "rejected": m.rejected,
                   "depth": summary.depth},
        "span_s": summary.span_s,
        "t_ns_range": [int(t_k.min()), int(t_k.max())],
        "sessions": [{"name": "import", "frames": summary.total, "kept": summary.kept}],
        "warnings": summary.warnings,
    }
    if intrinsics is not None:
        manifest["intrinsics"] = dict(zip(("fx", "fy", "cx", "cy"),
                                          (float(v) for v in intrinsics)))
        if distortion is not None:
            manifest["intrinsics"]["distortion"] = [float(v) for v in distortion]
    if summary.depth.get("with_depth"):
        manifest["depth"] = {"dir": dfmt.DEPTH_DIR, "scale_m": float(src.depth_scale_m or 0)}
        if t_color_depth is not None:
            manifest["depth"]["t_color_depth"] = np.asarray(t_color_depth,
                                                            np.float64).tolist()
    return manifest


def import_dataset(out: str | Path, config: ImportConfig | None = None, *,
                   images: str | Path | None = None, pattern: str | None = None,
                   poses: str | Path | None = None, tum_rgbd: str | Path | None = None,
                   depth: str | Path | None = None, depth_pattern: str | None = None,
                   intrinsics: tuple[float, float, float, float] | None = None,
                   distortion: tuple[float, ...] | None = None,
                   t_color_depth: np.ndarray | None = None, up: np.ndarray | None = None,
                   overwrite: bool = False, pose_format: str | None = None,
                   depth_scale_m: float | None = None, fps: float | None = None,
                   max_dt_s: float | None = None, labels_frame: str | None = None,
                   split_pattern: dfmt.BlockPattern | str | None = None,
                   select_fraction: float | None = None, test_fraction: float | None = None,
                   seed: int | None = None, plot: bool | None = None) -> ImportSummary:
    """Import an image sequence with poses (and depth) as a dataset at ``out``.

    Either ``tum_rgbd`` (a folder with ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``) or
    ``images`` with ``poses`` (a CSV, a TUM trajectory, or a folder of per-frame 4x4
    camera-to-world matrices) is given. ``up``: the source world's up direction (default +z).
    ``distortion``: the colour camera's OpenCV distortion coefficients (the images are kept as
    they are; the map undistorts keypoints); ``t_color_depth``: the depth camera's pose in the
    colour camera when the depth images are not registered to colour (the map reprojects them).

    The steps: the inputs (:func:`read_sources`), the frames matched to poses and depth
    (:func:`match_frames`), the frames written (:func:`write_frames`), the splits
    (:func:`~youbotloc.dataset.format.write_splits`) and the manifest
    (:func:`import_manifest`).

    Args:
        config: the ``dataset_import`` settings (pose format, depth scale, fps, max_dt_s,
            labels frame, split, plot; default: the section's defaults). The keyword arguments
            ``pose_format`` ... ``plot``, when given, are set over it (:func:`import_settings`).

    Raises:
        UsageError: contradictory or missing options.
        DatasetError: unreadable inputs, or no frame could be kept.
        PluginError: ``plot`` without matplotlib (the ``plot`` extra).
        ConfigError: a setting out of its range.
    """
    out = Path(out)
    dfmt.check_out(out, overwrite=overwrite)  # before any work; checked again when renaming
    cfg = import_settings(config, pose_format=pose_format, depth_scale_m=depth_scale_m,
                          fps=fps, max_dt_s=max_dt_s, labels_frame=labels_frame,
                          split_pattern=split_pattern, select_fraction=select_fraction,
                          test_fraction=test_fraction, seed=seed, plot=plot)
    _check_camera(intrinsics, distortion, t_color_depth)
    plotting = cfg.plot and can_plot("the trajectory plot")  # before any work
    up_v = np.asarray(up if up is not None else (0.0, 0.0, 1.0), np.float64)
    r_map_src = gravity_alignment(up_v)
    src = read_sources(cfg, r_map_src, images=images, pattern=pattern, poses=poses,
                       tum_rgbd=tum_rgbd, depth=depth, depth_pattern=depth_pattern,
                       up_given=up is not None)
    frame_kind = label_frame(src.format, cfg.labels_frame)
    m = match_frames(src, int(round(cfg.max_dt_s * 1e9)))
    m.warnings.extend(_principal_point_warning(intrinsics, m.size))
    summary = ImportSummary(out=out, source_format=src.format, label_frame=frame_kind,
                            total=len(src.files))
    with dfmt.staged_dataset(out, overwrite=overwrite) as tmp, \
            dfmt.DatasetWriter(tmp, overwrite=True) as w:
        depth_counts = write_frames(w, src, m)
        t_k = src.frame_t[m.keep]
        for kind, sp in dfmt.write_splits(w, t_k, cfg.split).items():
            m.warnings.extend(dfmt.empty_roles(kind, sp))
            summary.splits[kind] = {r: len(v) for r, v in zip(dfmt.ROLES, sp)}
        w.close()
        summary.kept = int(m.keep.size)
        summary.span_s = float((t_k.max() - t_k.min()) / 1e9)
        summary.rejected = m.rejected
        summary.depth = depth_counts if src.depth_files else {}
        summary.warnings = m.warnings
        manifest = import_manifest(src, m, summary, cfg, _projection(src.format, up_v, r_map_src),
                                   intrinsics, distortion, t_color_depth)
        if plotting:
            xy = m.pose[m.keep]
            plot_trajectory(tmp / "trajectory.png", t_k, src.poses.x[xy], src.poses.y[xy],
                            title=f"{out.name}: {summary.kept} frames, {src.format} poses")
            manifest["plot"] = "trajectory.png"
        w.write_manifest(manifest)
    return summary


def _matrix_poses(files: list[Path], frame_t: np.ndarray, by_stem: dict[str, Path],
                  r_map_src: np.ndarray) -> _Poses:
    n = len(files)
    m = np.full((n, 4, 4), np.nan)
    missing = np.zeros(n, bool)
    broken = np.zeros(n, bool)
    first_err = ""
    for i, f in enumerate(files):
        src = by_stem.get(f.stem)
        if src is None:
            missing[i] = True
            continue
        try:
            m[i] = read_matrix(src)
        except DatasetError as err:
            broken[i] = True
            first_err = first_err or str(err)
    if first_err:
        log.warning("per-frame matrices: %d unreadable, the first: %s", int(broken.sum()),
                    first_err)
    ps = _six_dof_poses(frame_t, m, r_map_src)
    ps.bad[missing] = "no_matrix_file"
    ps.bad[broken] = "bad_matrix"
    return ps


def _projection(fmt_name: str, up: np.ndarray, r_map_src: np.ndarray) -> dict[str, Any]:
    if fmt_name == "csv":
        return {"input": "planar x, y, yaw (CSV)", "pose_convention": "as given",
                "up_source": None}
    return {"input": "6-DoF T_src_cam", "pose_convention": "camera-to-world",
            "camera_axes": "optical: x right, y down, z forward",
            "up_source": [float(v) for v in up],
            "R_map_src": np.round(r_map_src, 12).tolist(),
            "planar": "x, y of the optical centre; yaw = heading of the optical axis on the "
                      "floor (image up when it looks straight down)"}
