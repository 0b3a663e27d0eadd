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

Over 600 lines, on purpose: the readers of the foreign layouts (intrinsics, matrices, file lists,
the TUM association) and the projection serve this one import and are tested through it.
"""

from __future__ import annotations

import glob
import logging
import math
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc import __version__
from youbotloc.dataset import MAX_DT_S, MAX_FPS, MIN_FPS
from youbotloc.dataset import format as dfmt
from youbotloc.dataset.labels import (
    check_ns,
    read_pose_csv,
    read_tum_poses,
    rotation_from_quaternion,
    seconds_to_ns,
    tum_lines,
)
from youbotloc.dataset.plot import plot_trajectory, require_matplotlib
from youbotloc.errors import DatasetError, ImageError, UsageError
from youbotloc.files import file_sha256, read_text
from youbotloc.geometry import camera_planar, gravity_alignment, is_rigid
from youbotloc.images import probe_image

log = logging.getLogger(__name__)

POSE_FORMATS = ("auto", "csv", "tum", "matrices")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
TUM_DEPTH_SCALE_M = 1.0 / 5000.0
#: the largest position (m) taken as a real pose; farther is a corrupt record
MAX_ABS_POSITION_M = 1.0e4

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


# -- option parsing ----------------------------------------------------------------------
def _numbers(text: str, what: str) -> list[float]:
    try:
        v = [float(p) for p in re.split(r"[\s,;]+", text.strip()) if p]
    except ValueError as err:
        raise UsageError(f"{what}: not numbers: {text.strip()[:60]!r}") from err
    if not all(math.isfinite(x) for x in v):
        raise UsageError(f"{what}: numbers must be finite")
    return v


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``fx fy cx cy`` (pixels) from ``"fx fy cx cy"`` or a text file with a 3x3 ``K``."""
    p = Path(text)
    if p.is_file():
        raw = read_text(p, what="--intrinsics file", error=UsageError)
        v = _numbers(re.sub(r"#.*", "", raw), f"--intrinsics {p}")
        if len(v) != 9:
            raise UsageError(f"--intrinsics {p}: expected a 3x3 matrix (9 numbers), "
                             f"got {len(v)}")
        k = np.asarray(v).reshape(3, 3)
        if abs(k[0, 1]) > 1e-9 or np.any(np.abs(k[2] - (0, 0, 1)) > 1e-9) or k[1, 0] != 0:
            raise UsageError(f"--intrinsics {p}: not a pinhole K "
                             "([[fx 0 cx] [0 fy cy] [0 0 1]])")
        fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    else:
        v = _numbers(text, "--intrinsics")
        if len(v) != 4:
            raise UsageError(f"--intrinsics {text!r}: expected \"fx fy cx cy\" or a file "
                             "with a 3x3 matrix")
        fx, fy, cx, cy = v
    if fx <= 0 or fy <= 0:
        raise UsageError(f"--intrinsics: focal lengths must be positive, got {fx}, {fy}")
    return fx, fy, cx, cy


def parse_distortion(text: str) -> tuple[float, ...]:
    """Lens distortion coefficients in OpenCV's order (``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3
    s4 [tx ty]]]]``: 4, 5, 8, 12 or 14 numbers), inline or in a text file."""
    p = Path(text)
    what = f"--distortion {p}" if p.is_file() else "--distortion"
    if p.is_file():
        text = read_text(p, what="--distortion file", error=UsageError)
    v = _numbers(re.sub(r"#.*", "", text), what)
    if len(v) not in dfmt.DISTORTION_LENGTHS:
        raise UsageError(f"{what}: expected 4, 5, 8, 12 or 14 coefficients (OpenCV order k1 k2 "
                         f"p1 p2 k3 ...), got {len(v)}")
    if any(abs(x) > 1e3 for x in v):
        raise UsageError(f"{what}: coefficients over 1000 in magnitude are not a lens")
    return tuple(v)


def parse_transform(text: str, what: str) -> np.ndarray:
    """A rigid 4x4 transform: a text file (4x4 or 3x4) or 12 / 16 numbers inline."""
    p = Path(text)
    if p.is_file():
        try:
            t = read_matrix(p)
        except DatasetError as err:
            raise UsageError(f"{what}: {err}") from err
    else:
        v = _numbers(text, what)
        if len(v) not in (12, 16):
            raise UsageError(f"{what}: expected a file or 12 / 16 numbers (row-major 3x4 or "
                             f"4x4), got {len(v)}")
        t = np.eye(4)
        t[: len(v) // 4] = np.asarray(v).reshape(-1, 4)
    if not is_rigid(t):
        raise UsageError(f"{what}: not a rigid transform (orthonormal rotation, last row "
                         "0 0 0 1)")
    if np.abs(t[:3, 3]).max() > 10.0:
        raise UsageError(f"{what}: a translation over 10 m is not a sensor mount")
    return t


def parse_up(text: str) -> np.ndarray:
    """An "up" direction: an axis (``z``, ``-y``, ``+x``) or three numbers."""
    t = text.strip().lower()
    m = re.fullmatch(r"([+-]?)([xyz])", t)
    if m:
        return np.asarray(_AXES[m.group(2)]) * (-1.0 if m.group(1) == "-" else 1.0)
    v = _numbers(t, "--up")
    if len(v) != 3 or math.hypot(*v) < 1e-9:
        raise UsageError(f"--up {text!r}: expected an axis (x, -y, z, ...) or three numbers "
                         "of a non-zero vector")
    return np.asarray(v) / math.hypot(*v)


def parse_gravity(text: str) -> np.ndarray:
    """The gravity direction (points down) as three numbers: up is its opposite."""
    v = _numbers(text, "--gravity")
    if len(v) != 3 or math.hypot(*v) < 1e-9:
        raise UsageError(f"--gravity {text!r}: expected three numbers of a non-zero vector")
    return -np.asarray(v) / math.hypot(*v)


# -- readers -----------------------------------------------------------------------------
def read_matrix(path: Path) -> np.ndarray:
    """A 4x4 (or 3x4) transform from a text file; :class:`DatasetError` when malformed."""
    try:
        raw = read_text(path, what="matrix file", max_bytes=1 << 16, error=DatasetError)
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: missing matrix file") from err
    try:
        v = [float(p) for p in re.split(r"[\s,;]+", re.sub(r"#.*", "", raw).strip()) if p]
    except ValueError as err:
        raise DatasetError(f"{path}: not a matrix: {err}") from err
    if len(v) not in (12, 16):
        raise DatasetError(f"{path}: expected a 4x4 matrix (16 numbers) or 3x4 (12), "
                           f"got {len(v)}")
    t = np.eye(4)
    t[: len(v) // 4] = np.asarray(v).reshape(-1, 4)
    if len(v) == 16 and np.any(np.abs(t[3] - (0, 0, 0, 1)) > 1e-9):
        raise DatasetError(f"{path}: last row of a rigid transform must be 0 0 0 1")
    return t


def read_file_list(path: Path) -> list[tuple[int, str]]:
    """A TUM file list (``rgb.txt``, ``depth.txt``): ``timestamp filename`` lines."""
    out: list[tuple[int, str]] = []
    for lineno, parts in tum_lines(path):
        if len(parts) < 2:
            raise DatasetError(f"{path}:{lineno}: expected 'timestamp filename'")
        try:
            t = seconds_to_ns(parts[0])
        except ValueError as err:
            raise DatasetError(f"{path}:{lineno}: {err}") from err
        rel = parts[1]
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise DatasetError(f"{path}:{lineno}: file {rel!r} leaves the sequence folder")
        out.append((t, rel))
    return out


def stem_time_ns(stem: str) -> int | None:
    """A frame time from a file stem: seconds (``1305031102.175304``), or integer ns when it
    has more than 13 digits; ``None`` when the stem is not a number.

    Raises:
        ValueError: a number past the int64 nanosecond range (year 2262).
    """
    if re.fullmatch(r"\d{14,}", stem):
        return check_ns(int(stem), stem)
    if re.fullmatch(r"\d+(\.\d+)?", stem):
        return seconds_to_ns(stem)
    return None


def associate(ta: np.ndarray, tb: np.ndarray, max_dt_ns: int, *,
              one_to_one: bool = True) -> np.ndarray:
    """For each time in ``ta`` the index of its partner in ``tb`` (``-1``: none) within
    ``max_dt_ns``. ``one_to_one``: pairs taken greedily by smallest difference, each ``tb``
    used once (TUM's ``associate.py``); otherwise each ``ta`` takes its nearest ``tb`` (a
    sparse pose log may serve several frames)."""
    ta = np.asarray(ta, np.int64)
    tb = np.asarray(tb, np.int64)
    out = np.full(ta.size, -1, np.int64)
    if ta.size == 0 or tb.size == 0:
        return out
    order = np.argsort(tb, kind="stable")
    tbs = tb[order]
    if not one_to_one:
        k = np.searchsorted(tbs, ta)
        lo, hi = np.clip(k - 1, 0, tbs.size - 1), np.clip(k, 0, tbs.size - 1)
        j = np.where(np.abs(tbs[lo] - ta) <= np.abs(tbs[hi] - ta), lo, hi)
        ok = np.abs(tbs[j] - ta) <= max_dt_ns
        out[ok] = order[j[ok]]
        return out
    lo = np.searchsorted(tbs, ta - max_dt_ns, side="left")
    hi = np.searchsorted(tbs, ta + max_dt_ns, side="right")
    ia_l: list[np.ndarray] = []
    jb_l: list[np.ndarray] = []
    for i in np.flatnonzero(hi > lo):
        j = np.arange(lo[i], hi[i])
        ia_l.append(np.full(j.size, i))
        jb_l.append(j)
    if not ia_l:
        return out
    ia, jb = np.concatenate(ia_l), np.concatenate(jb_l)
    d = np.abs(ta[ia] - tbs[jb])
    used_a = np.zeros(ta.size, bool)
    used_b = np.zeros(tb.size, bool)
    for k in np.lexsort((jb, ia, d)):
        a, b = ia[k], jb[k]
        if not used_a[a] and not used_b[b]:
            used_a[a] = used_b[b] = True
            out[a] = order[b]
    return out


def list_images(src: str | Path, pattern: str | None = None) -> list[Path]:
    """Image files of a folder (filtered by ``pattern``, a glob on the name) or of a glob."""
    s = str(src)
    p = Path(s)
    if p.is_dir():
        cands = sorted(q for q in p.iterdir() if q.is_file())
        if pattern:
            cands = [q for q in cands if q.match(pattern)]
        else:
            cands = [q for q in cands if q.suffix.lower() in IMAGE_SUFFIXES]
    elif glob.has_magic(s):
        cands = sorted(Path(q) for q in glob.glob(s) if Path(q).is_file())
        if pattern:
            cands = [q for q in cands if q.match(pattern)]
    else:
        raise UsageError(f"{s}: no such image folder (and not a glob)")
    if not cands:
        raise DatasetError(f"{s}: no image matches"
                           + (f" --pattern {pattern!r}" if pattern else ""))
    return cands


def _times(files: list[Path], fps: float | None, what: str) -> np.ndarray:
    if fps is not None:
        if len(files) / fps * 1e9 >= 2**63:
            raise UsageError(f"--fps {fps:g}: {len(files)} frames would run past the int64 "
                             "nanosecond range")
        return (np.arange(len(files)) * (1e9 / fps)).round().astype(np.int64)
    t: list[int | None] = []
    for f in files:
        try:
            t.append(stem_time_ns(f.stem))
        except ValueError as err:
            raise DatasetError(f"{what} {f.name}: {err}") from err
    bad = next((f for f, v in zip(files, t) if v is None), None)
    if bad is not None:
        raise UsageError(f"{what} {bad.name}: no time in the file name (a number of seconds, "
                         "or ns); pass --fps to time frames by their order")
    return np.asarray(t, np.int64)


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


def import_dataset(out: str | Path, *, images: str | Path | None = None,
                   pattern: str | None = None, poses: str | Path | None = None,
                   pose_format: str = "auto", tum_rgbd: str | Path | None = None,
                   depth: str | Path | None = None, depth_pattern: str | None = None,
                   depth_scale_m: float | None = None,
                   intrinsics: tuple[float, float, float, float] | None = None,
                   distortion: tuple[float, ...] | None = None,
                   t_color_depth: np.ndarray | None = None,
                   up: np.ndarray | None = None, fps: float | None = None,
                   max_dt_s: float = 0.02, labels_frame: str = "camera",
                   split_pattern: dfmt.BlockPattern | str = dfmt.DEFAULT_BLOCK_PATTERN,
                   select_fraction: float = 0.1, test_fraction: float = 0.1, seed: int = 0,
                   overwrite: bool = False, plot: bool = True) -> ImportSummary:
    """Import an image sequence with poses (and depth) as a dataset at ``out``.

    Either ``tum_rgbd`` (a folder with ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``) or
    ``images`` with ``poses`` (a CSV, a TUM trajectory, or a folder of per-frame 4x4
    camera-to-world matrices) is given. ``up``: the source world's up direction (default +z).
    ``distortion``: the colour camera's OpenCV distortion coefficients (the images are kept as
    they are; the map undistorts keypoints); ``t_color_depth``: the depth camera's pose in the
    colour camera when the depth images are not registered to colour (the map reprojects them).

    Raises:
        UsageError: contradictory or missing options.
        DatasetError: unreadable inputs, or no frame could be kept.
        PluginError: ``plot`` without matplotlib (the ``plot`` extra).
    """
    out = Path(out)
    dfmt.check_out(out, overwrite=overwrite)  # before any work; checked again when renaming
    if distortion is not None and intrinsics is None:
        raise UsageError("--distortion needs --intrinsics (the coefficients belong to a K)")
    if distortion is not None and len(distortion) not in dfmt.DISTORTION_LENGTHS:
        raise UsageError(f"distortion: 4, 5, 8, 12 or 14 coefficients, got {len(distortion)}")
    if t_color_depth is not None and not is_rigid(np.asarray(t_color_depth, np.float64)):
        raise UsageError("depth-to-colour transform: not a rigid 4x4 transform")
    if plot:
        require_matplotlib("the trajectory plot (--no-plot skips it)")
    pattern_ = (dfmt.parse_block_pattern(split_pattern) if isinstance(split_pattern, str)
                else split_pattern)
    dfmt.check_fractions(select_fraction, test_fraction)
    if not (math.isfinite(max_dt_s) and 0 < max_dt_s <= MAX_DT_S):
        raise UsageError(f"--max-dt must be > 0 and <= {MAX_DT_S:g} s, got {max_dt_s}")
    if fps is not None and not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise UsageError(f"--fps must be {MIN_FPS:g} to {MAX_FPS:g}, got {fps}")
    if depth_scale_m is not None and not (math.isfinite(depth_scale_m) and depth_scale_m > 0):
        raise UsageError(f"--depth-scale must be positive, got {depth_scale_m}")
    if labels_frame not in ("camera", "base"):
        raise UsageError(f"--labels-frame must be camera or base, got {labels_frame!r}")
    max_dt = int(round(max_dt_s * 1e9))
    up_v = np.asarray(up if up is not None else (0.0, 0.0, 1.0), np.float64)
    r_map_src = gravity_alignment(up_v)

    # 1. the frames, their times, the pose log and the depth list
    depth_files: list[Path] = []
    depth_t = np.zeros(0, np.int64)
    source: dict[str, Any] = {}
    if tum_rgbd is not None:
        if images is not None or poses is not None:
            raise UsageError("--tum-rgbd reads rgb.txt and groundtruth.txt; do not also give "
                             "images or --poses")
        root = Path(tum_rgbd)
        for name in ("rgb.txt", "groundtruth.txt"):
            if not (root / name).is_file():
                raise DatasetError(f"{root}: no {name} (not a TUM RGB-D sequence folder)")
        rgb = read_file_list(root / "rgb.txt")
        if not rgb:
            raise DatasetError(f"{root / 'rgb.txt'}: no frames")
        files = [root / rel for _, rel in rgb]
        frame_t = np.asarray([t for t, _ in rgb], np.int64)
        if (root / "depth.txt").is_file():
            dl = read_file_list(root / "depth.txt")
            depth_files = [root / rel for _, rel in dl]
            depth_t = np.asarray([t for t, _ in dl], np.int64)
        if depth_scale_m is None:
            depth_scale_m = TUM_DEPTH_SCALE_M
        fmt_name = "tum_rgbd"
        pt, pm = _tum_matrices(root / "groundtruth.txt")
        pose_set = _six_dof_poses(pt, pm, r_map_src)
        clock = "tum: rgb.txt / groundtruth.txt timestamps (Unix time of the recording)"
        source = {"tum_rgbd": str(root.resolve())}
    else:
        if images is None or poses is None:
            raise UsageError("dataset import needs --tum-rgbd DIR, or IMAGES with --poses FILE")
        files = list_images(images, pattern)
        ppath = Path(poses)
        if not ppath.exists():
            raise DatasetError(f"{ppath}: no such pose file or folder")
        fmt_name = pose_format
        if fmt_name == "auto":
            fmt_name = ("matrices" if ppath.is_dir() else
                        "csv" if ppath.suffix.lower() == ".csv" else "tum")
        if fmt_name not in POSE_FORMATS[1:]:
            raise UsageError(f"--poses-format {pose_format!r}: one of {', '.join(POSE_FORMATS)}")
        if fmt_name == "matrices":
            if not ppath.is_dir():
                raise UsageError(f"--poses {ppath}: per-frame matrices need a folder")
            by_stem: dict[str, Path] = {}
            for q in sorted(ppath.iterdir()):
                if q.is_file() and q.suffix.lower() in (".txt", ".csv", ".mat4", ""):
                    by_stem.setdefault(q.stem, q)
            frame_t = _times(files, fps, "frame")
            pose_set = _matrix_poses(files, frame_t, by_stem, r_map_src)
        else:
            frame_t = _times(files, fps, "frame")
            if fmt_name == "csv":
                if up is not None:
                    raise UsageError("--up/--gravity apply to 6-DoF poses (TUM, matrices), "
                                     "not to a planar CSV")
                t, x, y, yaw = read_pose_csv(ppath)
                pose_set = _planar_poses(t, x, y, yaw)
            else:
                pt, pm = _tum_matrices(ppath)
                pose_set = _six_dof_poses(pt, pm, r_map_src)
        if depth is not None:
            depth_files = list_images(depth, depth_pattern or "*.png")
            depth_t = _times(depth_files, fps, "depth image")
            if depth_scale_m is None:
                raise UsageError("--depth needs --depth-scale (metres per depth unit, e.g. "
                                 "0.001 for millimetres, 0.0002 for TUM)")
        clock = ("frame order at --fps (no source clock)" if fps is not None
                 else "file-name timestamps (the source's clock)")
        source = {"images": str(images), "pattern": pattern, "poses": str(ppath.resolve()),
                  "depth": None if depth is None else str(depth),
                  "depth_pattern": depth_pattern}
    if fmt_name == "csv" and labels_frame != "camera":
        frame_kind = labels_frame
    else:
        frame_kind = "camera"
    if fmt_name != "csv" and labels_frame != "camera":
        raise UsageError("6-DoF camera poses locate the camera; --labels-frame base applies "
                         "to a planar CSV only")
    names = [f.name for f in files]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"two frames named {dup}; import one folder at a time")

    # 2. check the image files (decoded once here, never re-encoded)
    n = len(files)
    total = n
    rejected: dict[str, int] = {"no_pose": 0, "non_finite_pose": 0, "absurd_pose": 0,
                                "not_a_rotation": 0, "no_matrix_file": 0, "bad_matrix": 0,
                                "unreadable_image": 0, "truncated_image": 0,
                                "image_too_large": 0, "image_16bit": 0, "size_mismatch": 0,
                                "duplicate_time": 0}
    reason = np.full(n, "", dtype=object)
    # the header of each (its size, bit depth, and whether it is whole), never the pixels
    with ThreadPoolExecutor(max_workers=4) as pool:
        shapes = list(pool.map(_image_kind, files))
    for i, (why, _wh) in enumerate(shapes):
        reason[i] = why
    size = _common_size([wh for why, wh in shapes if not why])
    for i, (why, wh) in enumerate(shapes):
        if not why and wh != size:
            reason[i] = "size_mismatch"

    # 3. associate: frames <-> poses (matrices are matched by stem), frames <-> depth
    ok = reason == ""
    _, first = np.unique(frame_t[ok], return_index=True)
    repeated = np.ones(int(ok.sum()), bool)
    repeated[first] = False
    reason[np.flatnonzero(ok)[repeated]] = "duplicate_time"
    ok = reason == ""
    pidx = np.full(n, -1, np.int64)
    if fmt_name == "matrices":
        pidx[ok] = np.flatnonzero(ok)
    else:
        pidx[ok] = associate(frame_t[ok], pose_set.t_ns, max_dt, one_to_one=False)
    reason[ok & (pidx < 0)] = "no_pose"
    has = ok & (pidx >= 0)
    reason[has] = pose_set.bad[pidx[has]]
    didx = np.full(n, -1, np.int64)
    if depth_files:
        ok = reason == ""
        didx[ok] = associate(frame_t[ok], depth_t, max_dt)
    for r in reason:
        if r:
            rejected[str(r)] = rejected.get(str(r), 0) + 1
    keep = np.flatnonzero(reason == "")
    keep = keep[np.argsort(frame_t[keep], kind="stable")]
    warnings: list[str] = []
    if rejected["image_16bit"]:
        warnings.append(f"{rejected['image_16bit']} 16-bit images among the colour frames "
                        "(depth maps?); pass --pattern to pick the colour frames only")
    if rejected["size_mismatch"] and size is not None:
        warnings.append(f"{rejected['size_mismatch']} frames are not {size[0]}x{size[1]} like "
                        "most, and were left out")
    if keep.size == 0 or size is None:
        raise DatasetError(f"no frame could be imported ({total} frames; rejected: "
                           + ", ".join(f"{k} {v}" for k, v in rejected.items() if v)
                           + "); check --max-dt, --poses and --pattern")
    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics
        if not (0 <= cx <= size[0] and 0 <= cy <= size[1]):
            warnings.append(f"intrinsics principal point ({cx:g}, {cy:g}) lies outside the "
                            f"{size[0]}x{size[1]} image")

    # 4. write, into a temporary sibling first
    depth_counts = {"with_depth": 0, "without_depth": 0, "depth_unreadable": 0,
                    "depth_not_16bit": 0, "depth_size_mismatch": 0}
    summary = ImportSummary(out=out, source_format=fmt_name, label_frame=frame_kind,
                            total=total)
    with dfmt.staged_dataset(out, overwrite=overwrite) as tmp:
        with dfmt.DatasetWriter(tmp, overwrite=True) as w:
            for i in (int(k) for k in keep):
                rel = w.add_image(files[i], files[i].name)
                geo_depth = ""
                if depth_files:
                    j = int(didx[i])
                    why = _depth_problem(depth_files[j], size) if j >= 0 else "without_depth"
                    if why:
                        depth_counts[why] += 1
                    else:
                        geo_depth = w.add_image(depth_files[j], depth_files[j].name,
                                                folder=dfmt.DEPTH_DIR)
                        depth_counts["with_depth"] += 1
                p = int(pidx[i])
                t_map = None if pose_set.t_map_cam is None else pose_set.t_map_cam[p]
                w.add(dfmt.LabelRow(rel, int(frame_t[i]), float(pose_set.x[p]),
                                    float(pose_set.y[p]), math.degrees(float(pose_set.yaw[p])),
                                    "import", int(i)),
                      dfmt.FrameGeometry(depth=geo_depth, t_map_cam=t_map)
                      if (geo_depth or t_map is not None) else None)
            t_k = frame_t[keep]
            splits = {
                "time_block": (dfmt.time_block_split(t_k, pattern_), pattern_.to_dict()),
                "random": (dfmt.random_split(keep.size, select_fraction=select_fraction,
                                             test_fraction=test_fraction, seed=seed),
                           {"select_fraction": select_fraction, "test_fraction": test_fraction,
                            "seed": seed}),
            }
            for kind, (sp, params) in splits.items():
                w.write_split(kind, sp, params)
                warnings.extend(dfmt.empty_roles(kind, sp))
                summary.splits[kind] = {r: len(v) for r, v in zip(dfmt.ROLES, sp)}
            w.close()
            summary.kept = int(keep.size)
            summary.span_s = float((t_k.max() - t_k.min()) / 1e9)
            summary.rejected = rejected
            summary.depth = depth_counts if depth_files else {}
            summary.warnings = warnings
            manifest: dict[str, Any] = {
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "software": {"youbotloc": __version__},
                "source": {"kind": "import", "format": fmt_name, **source},
                "image": {"width": size[0], "height": size[1], "resized": False},
                "camera": {"mode": "import", "eye": "left", "width": size[0],
                           "height": size[1], "fps": fps, "calibration": None},
                "label_source": f"import:{fmt_name}",
                "label_frame": frame_kind,
                "projection": _projection(fmt_name, up_v, r_map_src),
                "association": {"max_dt_s": max_dt_s,
                                "poses": "nearest time",
                                "depth": "nearest time, greedy by smallest difference, each "
                                         "depth image used once (TUM associate.py)"},
                "clock": clock,
                "arm_viewing_pose": None,
                "camera_in_base": None,
                "counts": {"frames": total, "kept": summary.kept, "rejected": rejected,
                           "depth": summary.depth},
                "span_s": summary.span_s,
                "t_ns_range": [int(t_k.min()), int(t_k.max())],
                "sessions": [{"name": "import", "frames": total, "kept": summary.kept}],
                "labels_sha256": file_sha256(tmp / dfmt.LABELS_FILE),
                "warnings": warnings,
            }
            if intrinsics is not None:
                manifest["intrinsics"] = dict(zip(("fx", "fy", "cx", "cy"),
                                                  (float(v) for v in intrinsics)))
                if distortion is not None:
                    manifest["intrinsics"]["distortion"] = [float(v) for v in distortion]
            if depth_counts["with_depth"]:
                manifest["depth"] = {"dir": dfmt.DEPTH_DIR, "scale_m": float(depth_scale_m or 0)}
                if t_color_depth is not None:
                    manifest["depth"]["t_color_depth"] = np.asarray(
                        t_color_depth, np.float64).tolist()
            if plot:
                plot_trajectory(tmp / "trajectory.png", t_k, pose_set.x[pidx[keep]],
                                pose_set.y[pidx[keep]],
                                title=f"{out.name}: {summary.kept} frames, {fmt_name} poses")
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


def _image_kind(path: Path) -> tuple[str, tuple[int, int]]:
    """``(reason, (width, height))`` of a colour frame from its header
    (:func:`youbotloc.images.probe_image`); reason ``""`` when it is usable."""
    try:
        hdr = probe_image(path)
    except ImageError as err:
        log.debug("%s", err)
        return err.reason, (0, 0)
    if hdr.bit_depth != 8:
        return "image_16bit", (0, 0)
    return "", hdr.size


def _common_size(sizes: list[tuple[int, int]]) -> tuple[int, int] | None:
    """The size most frames have (the dataset's); :class:`DatasetError` when none has more
    than half of them: a folder of mixed sizes is not one camera's sequence."""
    if not sizes:
        return None
    counts: dict[tuple[int, int], int] = {}
    for wh in sizes:
        counts[wh] = counts.get(wh, 0) + 1
    size, n = max(counts.items(), key=lambda kv: kv[1])
    if 2 * n <= len(sizes):
        listed = ", ".join(f"{w}x{h} ({k})" for (w, h), k in
                           sorted(counts.items(), key=lambda kv: -kv[1])[:5])
        raise DatasetError(f"the frames come in {len(counts)} sizes ({listed}) and none has "
                           f"most of the {len(sizes)} readable frames: import the frames of "
                           "one camera and size at a time (--pattern)")
    return size


def _depth_problem(path: Path, size: tuple[int, int]) -> str:
    try:
        hdr = probe_image(path)
    except ImageError:
        return "depth_unreadable"
    if hdr.format != "png" or hdr.bit_depth != 16 or hdr.channels != 1:
        return "depth_not_16bit"
    if hdr.size != size:
        return "depth_size_mismatch"
    return ""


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
