"""Building a map from a dataset's fit rows: keyframes, local features and a 3D point each.

Keyframe poses come from the dataset's ``T_map_cam`` (geometry.csv) when present, else from
the planar label and the manifest's ``camera_in_base``. 3D points come from the depth image,
else the stereo right eye (SGBM with a left-right check), else two-view triangulation with the
next posed fit frame that is far enough away (mono). See docs/localize.md.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from youbotloc.config.parse import to_plain
from youbotloc.dataset.format import Dataset
from youbotloc.geometry import camera_planar, inverse, planar_to_matrix
from youbotloc.localize import points3d
from youbotloc.localize.config import MapConfig
from youbotloc.localize.errors import MapError
from youbotloc.localize.features import Extractor, global_descriptor, ratio_matches
from youbotloc.localize.mapfile import VERSION, save_map
from youbotloc.types import Pose2D

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapInfo:
    """What :func:`build_map` made."""

    path: Path
    sha256: str
    frames: int          # fit rows offered
    keyframes: int
    points: int
    bytes: int
    depth_source: str
    seconds: float

    @property
    def mb_per_1000_frames(self) -> float:
        return self.bytes / 1e6 * 1000.0 / max(1, self.frames)

    @property
    def seconds_per_1000_frames(self) -> float:
        return self.seconds * 1000.0 / max(1, self.frames)

    def describe(self) -> str:
        return (f"{self.path}: {self.keyframes} keyframes from {self.frames} frames, "
                f"{self.points} points ({self.depth_source}), {self.bytes / 1e6:.1f} MB "
                f"({self.mb_per_1000_frames:.1f} MB per 1000 frames), built in "
                f"{self.seconds:.1f} s; sha256 {self.sha256}")


def label_geometry(ds: Dataset) -> tuple[str, np.ndarray | None]:
    """``(label_frame, T_base_cam or None)`` of a dataset."""
    frame = str(ds.manifest.get("label_frame") or "camera")
    if frame not in ("camera", "base"):
        raise MapError(f"{ds.root}: label_frame {frame!r} is neither camera nor base")
    cib = ds.manifest.get("camera_in_base")
    t_bc = None
    if cib is not None:
        t_bc = np.asarray(cib, np.float64)
        if t_bc.shape != (4, 4) or not np.all(np.isfinite(t_bc)):
            raise MapError(f"{ds.root}: manifest camera_in_base is not a finite 4x4 matrix")
    return frame, t_bc


def label_pose(ds: Dataset, i: int) -> Pose2D:
    lab = ds.labels
    return Pose2D(float(lab["x_m"][i]), float(lab["y_m"][i]),
                  math.radians(float(lab["yaw_deg"][i])))


def frame_pose(ds: Dataset, i: int, label_frame: str, t_base_cam: np.ndarray | None
               ) -> np.ndarray:
    """``T_map_cam`` of row ``i``: the dataset's own, else from its label and the mount."""
    g = ds.geometry(i)
    if g.t_map_cam is not None:
        return np.asarray(g.t_map_cam, np.float64)
    if t_base_cam is None:
        raise MapError(f"{ds.root}: row {i} has no 6-DoF pose and the manifest no "
                       "camera_in_base to derive one from its planar label")
    lab = label_pose(ds, i)
    if label_frame == "base":
        return planar_to_matrix(lab.x, lab.y, lab.yaw) @ t_base_cam
    # camera labels: the labelled planar camera pose, then the camera's tilt and height
    off = camera_planar(t_base_cam)
    t_plane_cam = planar_to_matrix(*_xyyaw(inverse(off))) @ t_base_cam
    return planar_to_matrix(lab.x, lab.y, lab.yaw) @ t_plane_cam


def _xyyaw(p: Pose2D) -> tuple[float, float, float]:
    return p.x, p.y, p.yaw


def _read(path: Path, flags: int = cv2.IMREAD_GRAYSCALE) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise MapError(f"{path}: cannot read the image")
    return img


def _choose_source(ds: Dataset, cfg: MapConfig) -> str:
    has = {"depth": ds.depth_scale_m is not None, "stereo": ds.stereo_baseline_m is not None,
           "mono": True}
    if cfg.depth_source == "auto":
        return next(s for s in ("depth", "stereo", "mono") if has[s])
    if not has[cfg.depth_source]:
        raise MapError(f"{ds.root}: depth source {cfg.depth_source!r} asked for, but the "
                       "dataset has no " + ("depth images" if cfg.depth_source == "depth"
                                            else "right eye"))
    return cfg.depth_source


def select_keyframes(poses: list[np.ndarray], cfg: MapConfig) -> list[int]:
    """Indices into ``poses``: a frame is a keyframe unless one already is within
    ``keyframe_dist_m`` of its camera centre and ``keyframe_angle_deg`` of its optical axis."""
    chosen: list[int] = []
    centres = np.zeros((0, 3))
    axes = np.zeros((0, 3))
    cos_lim = math.cos(math.radians(cfg.keyframe_angle_deg))
    for i, t in enumerate(poses):
        c, z = t[:3, 3], t[:3, 2]
        if centres.size:
            near = np.linalg.norm(centres - c, axis=1) <= cfg.keyframe_dist_m
            if np.any(near & (axes @ z >= cos_lim)):
                continue
        chosen.append(i)
        centres = np.vstack([centres, c])
        axes = np.vstack([axes, z])
    if len(chosen) > cfg.max_keyframes:
        keep = np.linspace(0, len(chosen) - 1, cfg.max_keyframes).round().astype(int)
        chosen = [chosen[j] for j in np.unique(keep)]
    return chosen


def build_map(dataset: Dataset, rows: np.ndarray, out: Path, *, config: MapConfig | None = None,
              split_kind: str | None = None, overwrite: bool = False,
              workers: int = 2) -> MapInfo:
    """Build a map from ``rows`` (the fit rows of a split) of ``dataset`` into ``out``.

    Raises:
        MapError: no intrinsics, no usable pose, unreadable images, an existing ``out``
            (without ``overwrite``), or no keyframe with enough 3D points.
    """
    t_start = time.monotonic()
    cfg = config or MapConfig()
    ds = dataset
    out = Path(out)
    if out.exists() and not overwrite:
        raise MapError(f"{out}: already exists (choose another --out or pass --overwrite)")
    k = ds.intrinsics
    if k is None:
        raise MapError(f"{ds.root}: the manifest has no intrinsics (fx, fy, cx, cy); a map "
                       "needs the camera's calibration")
    rows = np.unique(np.asarray(rows, np.int64).reshape(-1))
    if rows.size == 0:
        raise MapError("no rows to build the map from")
    if rows.min() < 0 or rows.max() >= len(ds):
        raise MapError(f"rows out of range for {len(ds)} labels")
    label_frame, t_base_cam = label_geometry(ds)
    source = _choose_source(ds, cfg)
    poses = [frame_pose(ds, int(i), label_frame, t_base_cam) for i in rows]
    if label_frame == "base" and t_base_cam is None:
        # planar motion: the mount is the first frame's camera seen from its base label
        lab = label_pose(ds, int(rows[0]))
        t_base_cam = np.linalg.inv(planar_to_matrix(lab.x, lab.y, lab.yaw)) @ poses[0]
    kmat = np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1.0]])
    local = threading.local()  # OpenCV detectors and SGBM keep buffers: one set per thread

    def tools() -> tuple[Extractor, points3d.StereoDepth | None, Any]:
        if not hasattr(local, "ext"):
            local.ext = Extractor(cfg.features, cfg.n_features, cfg.grid,
                                  (cfg.fast_threshold, cfg.min_fast_threshold), cfg.normalize)
            local.stereo = points3d.StereoDepth(cfg.sgbm_disparities,
                                                lr_check_px=cfg.lr_check_px) \
                if source == "stereo" else None
            local.matcher = cv2.BFMatcher(local.ext.norm)
        return local.ext, local.stereo, local.matcher

    tools()  # unknown feature kinds fail here, before any work
    kf_sel = select_keyframes(poses, cfg)
    w, h = ds.image_size
    kf_rows: list[int] = []
    kf_t: list[np.ndarray] = []
    kf_lab: list[tuple[float, float, float]] = []
    kf_glob: list[np.ndarray] = []
    kps: list[np.ndarray] = []
    descs: list[np.ndarray] = []
    xyzs: list[np.ndarray] = []
    def one(j: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        i = int(rows[j])
        gray = _read(ds.image_path(i))
        if (w, h) != (0, 0) and gray.shape[:2] != (h, w):
            raise MapError(f"{ds.image_path(i)}: {gray.shape[1]}x{gray.shape[0]}, the manifest "
                           f"says {w}x{h}")
        ext, stereo, matcher = tools()
        xy, desc = ext(gray)
        pts = _points(ds, i, j, source, gray, xy, desc, k, kmat, cfg, stereo, ext, matcher,
                      rows, poses)
        ok = np.all(np.isfinite(pts), axis=1)
        if int(ok.sum()) < cfg.min_points:
            return None
        t = poses[j]
        xyz_map = pts[ok] @ t[:3, :3].T + t[:3, 3]
        return i, global_descriptor(gray), xy[ok], desc[ok], xyz_map.astype(np.float32)

    # OpenCV releases the GIL: two workers keep both cores busy; results stay in row order
    with ThreadPoolExecutor(max_workers=max(1, min(workers, 8))) as pool:
        results = list(pool.map(one, kf_sel))
    for j, r in zip(kf_sel, results):
        if r is None:
            continue
        i, glob, xy, desc, xyz = r
        lab = label_pose(ds, i)
        kf_rows.append(i)
        kf_t.append(poses[j])
        kf_lab.append((lab.x, lab.y, lab.yaw))
        kf_glob.append(glob)
        kps.append(xy)
        descs.append(desc)
        xyzs.append(xyz)
    if not kf_rows:
        raise MapError(f"{ds.root}: no keyframe had {cfg.min_points} features with 3D "
                       f"({source}); the map would be empty")
    sizes = np.array([len(x) for x in kps], np.int64)
    arrays: dict[str, np.ndarray] = {
        "kf_rows": np.array(kf_rows, np.int64),
        "kf_t_map_cam": np.array(kf_t, np.float64),
        "kf_label": np.array(kf_lab, np.float64),
        "kf_global": np.array(kf_glob, np.float32),
        "kf_start": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "kp": np.concatenate(kps).astype(np.float32),
        "desc": np.concatenate(descs),
        "xyz": np.concatenate(xyzs).astype(np.float32),
    }
    if w == 0:
        h, w = _read(ds.image_path(kf_rows[0])).shape[:2]
    meta: dict[str, Any] = {
        "dataset": {"path": str(Path(ds.root).resolve()), "manifest_sha256": ds.manifest_hash,
                    "labels_sha256": ds.manifest.get("labels_sha256")},
        "split_kind": split_kind,
        "rows": [int(r) for r in rows],
        "config": to_plain(cfg),
        "depth_source": source,
        "features": cfg.features,
        "intrinsics": {"fx": k[0], "fy": k[1], "cx": k[2], "cy": k[3]},
        "image_size": [int(w), int(h)],
        "label_frame": label_frame,
        "t_base_cam": None if t_base_cam is None else np.asarray(t_base_cam).tolist(),
        "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "writer_version": VERSION,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    sha = save_map(out, arrays, meta)
    info = MapInfo(out, sha, int(rows.size), len(kf_rows), int(sizes.sum()),
                   out.stat().st_size, source, time.monotonic() - t_start)
    log.info("%s", info.describe())
    return info


def _points(ds: Dataset, i: int, j: int, source: str, gray: np.ndarray, xy: np.ndarray,
            desc: np.ndarray, k: tuple[float, float, float, float], kmat: np.ndarray,
            cfg: MapConfig, stereo: points3d.StereoDepth | None, ext: Extractor,
            matcher: Any, rows: np.ndarray, poses: list[np.ndarray]) -> np.ndarray:
    nan = np.full((len(xy), 3), np.nan)
    if len(xy) == 0:
        return nan
    g = ds.geometry(i)
    if source == "depth":
        if not g.depth:
            return nan
        d = cv2.imread(str(ds.root / g.depth), cv2.IMREAD_UNCHANGED)
        if d is None or d.dtype != np.uint16 or d.shape[:2] != gray.shape[:2]:
            raise MapError(f"{ds.root / g.depth}: not a 16-bit depth image of the frame's size")
        scale = ds.depth_scale_m
        assert scale is not None
        return points3d.from_depth(d, scale, xy, k, cfg.min_depth_m, cfg.max_depth_m)
    if source == "stereo":
        if not g.right:
            return nan
        right = _read(ds.root / g.right)
        if right.shape != gray.shape:
            raise MapError(f"{ds.root / g.right}: right eye size differs from the left")
        b = ds.stereo_baseline_m
        assert b is not None and stereo is not None
        return stereo.points(gray, right, xy, k, b, cfg.min_depth_m, cfg.max_depth_m)
    # mono: triangulate with the furthest of the next fit frames that is at most 0.6 m away
    # and looks the same way (more baseline, more parallax), at least 0.1 m away
    t_a = poses[j]
    best_jj, best_d = -1, 0.0
    for jj in range(j + 1, min(len(poses), j + 60)):
        t_b = poses[jj]
        dist = float(np.linalg.norm(t_b[:3, 3] - t_a[:3, 3]))
        if dist > 0.6 or float(t_a[:3, 2] @ t_b[:3, 2]) < math.cos(math.radians(25)):
            break
        if dist >= 0.1 and dist > best_d:
            best_jj, best_d = jj, dist
    if best_jj < 0:
        return nan
    xy_b, desc_b = ext(_read(ds.image_path(int(rows[best_jj]))))
    m = ratio_matches(matcher, desc, desc_b, 0.8, mutual=True)
    if len(m) < 8:
        return nan
    pts = points3d.triangulate(xy[m[:, 0]], xy_b[m[:, 1]], t_a, poses[best_jj], kmat,
                               cfg.min_depth_m, cfg.max_depth_m)
    out = nan.copy()
    out[m[:, 0]] = pts
    return out
