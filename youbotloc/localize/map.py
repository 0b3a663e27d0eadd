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
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from youbotloc.clock import utc_now_iso
from youbotloc.config.parse import to_plain
from youbotloc.dataset.format import Dataset
from youbotloc.files import check_output
from youbotloc.geometry import camera_planar, inverse, planar_to_matrix
from youbotloc.images import read_image
from youbotloc.localize import calibrate as cal_mod
from youbotloc.localize import points3d
from youbotloc.localize.api import GeometricFix
from youbotloc.localize.config import LocalizerConfig, MapConfig
from youbotloc.localize.errors import MapError
from youbotloc.localize.features import Extractor, global_descriptor, ratio_matches
from youbotloc.localize.localizer import MapLocalizer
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
    calibration: dict[str, Any] = field(default_factory=dict)

    @property
    def mb_per_1000_frames(self) -> float:
        return self.bytes / 1e6 * 1000.0 / max(1, self.frames)

    @property
    def seconds_per_1000_frames(self) -> float:
        return self.seconds * 1000.0 / max(1, self.frames)

    @property
    def keyframes_per_1000_frames(self) -> float:
        return self.keyframes * 1000.0 / max(1, self.frames)

    def describe(self) -> str:
        return (f"{self.path}: {self.keyframes} keyframes from {self.frames} frames "
                f"({self.keyframes_per_1000_frames:.0f} per 1000), {self.points} points "
                f"({self.depth_source}), {self.bytes / 1e6:.1f} MB "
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


def _read(path: Path) -> np.ndarray:
    """A grey frame through the one checked image reader (size from the header, bounded,
    truncation refused): a bad file is a one-line error, never a decoder's traceback."""
    return np.asarray(read_image(path, "gray"))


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


def select_keyframes(poses: list[np.ndarray], cfg: MapConfig,
                     taken: list[np.ndarray] | None = None) -> list[int]:
    """Indices into ``poses``: a frame is a keyframe unless one already is (``taken``, then
    those chosen here) within ``keyframe_dist_m`` of its camera centre and whose rotation
    differs by at most ``keyframe_angle_deg`` (the whole 3D rotation: turning, tilting and
    rolling all count; for a level camera that is the heading difference)."""
    chosen: list[int] = []
    centres = [t[:3, 3] for t in taken or []]
    rots = [t[:3, :3] for t in taken or []]
    # rotation angle <= a  <=>  trace(R1^T R2) >= 1 + 2 cos a
    tr_lim = 1.0 + 2.0 * math.cos(math.radians(cfg.keyframe_angle_deg))
    for i, t in enumerate(poses):
        c, r = t[:3, 3], t[:3, :3]
        if centres:
            near = np.linalg.norm(np.asarray(centres) - c, axis=1) <= cfg.keyframe_dist_m
            if near.any():
                tr = np.einsum("nij,ij->n", np.asarray(rots)[near], r)
                if np.any(tr >= tr_lim):
                    continue
        chosen.append(i)
        centres.append(c)
        rots.append(r)
    if len(chosen) > cfg.max_keyframes:
        keep = np.linspace(0, len(chosen) - 1, cfg.max_keyframes).round().astype(int)
        chosen = [chosen[j] for j in np.unique(keep)]
    return chosen


@dataclass(frozen=True)
class _Plan:
    """What every stage of a map build needs to know about the dataset."""

    ds: Dataset
    cfg: MapConfig
    rows: np.ndarray             # the fit rows, sorted
    poses: list[np.ndarray]      # T_map_cam of each of ``rows``
    label_frame: str
    t_base_cam: np.ndarray | None
    source: str                  # depth, stereo or mono
    k: tuple[float, float, float, float]
    kmat: np.ndarray
    distortion: np.ndarray | None
    t_color_depth: np.ndarray | None
    size: tuple[int, int]        # (w, h) of the manifest; (0, 0) unknown


@dataclass(frozen=True)
class _Keyframe:
    row: int
    j: int                       # index into the plan's rows
    glob: np.ndarray
    xy: np.ndarray               # undistorted pixels of the features with a 3D point
    desc: np.ndarray
    xyz: np.ndarray              # map-frame points (float32)


def _plan(ds: Dataset, rows: np.ndarray, cfg: MapConfig) -> _Plan:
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
    dist = ds.distortion
    return _Plan(ds, cfg, rows, poses, label_frame, t_base_cam, source, k, kmat,
                 None if dist is None else np.asarray(dist, np.float64),
                 ds.t_color_depth if source == "depth" else None, ds.image_size)


def _undistort(plan: _Plan, xy: np.ndarray) -> np.ndarray:
    return points3d.undistort(xy, plan.kmat, plan.distortion)


def _extract(plan: _Plan, idx: list[int], workers: int) -> list[_Keyframe | None]:
    """Features and 3D points of the plan's rows ``idx`` (None: too few 3D points), on
    ``workers`` threads (OpenCV releases the GIL), in order."""
    cfg = plan.cfg
    local = threading.local()  # OpenCV detectors and SGBM keep buffers: one set per thread

    def tools() -> tuple[Extractor, points3d.StereoDepth | None, Any]:
        if not hasattr(local, "ext"):
            local.ext = Extractor(cfg.features, cfg.n_features, cfg.grid,
                                  (cfg.fast_threshold, cfg.min_fast_threshold), cfg.normalize,
                                  cfg.feature_params)
            local.stereo = points3d.StereoDepth(cfg.sgbm_disparities,
                                                lr_check_px=cfg.lr_check_px) \
                if plan.source == "stereo" else None
            local.matcher = cv2.BFMatcher(local.ext.norm)
        return local.ext, local.stereo, local.matcher

    tools()  # unknown feature kinds fail here, before any work
    w, h = plan.size

    def one(j: int) -> _Keyframe | None:
        ds = plan.ds
        i = int(plan.rows[j])
        gray = _read(ds.image_path(i))
        if (w, h) != (0, 0) and gray.shape[:2] != (h, w):
            raise MapError(f"{ds.image_path(i)}: {gray.shape[1]}x{gray.shape[0]}, the manifest "
                           f"says {w}x{h}")
        ext, stereo, matcher = tools()
        xy, desc = ext(gray)
        xy_u = _undistort(plan, xy)
        pts = _points(plan, i, j, gray, xy, xy_u, desc, stereo, ext, matcher)
        ok = np.all(np.isfinite(pts), axis=1)
        if int(ok.sum()) < cfg.min_points:
            return None
        t = plan.poses[j]
        xyz_map = pts[ok] @ t[:3, :3].T + t[:3, 3]
        return _Keyframe(i, j, global_descriptor(gray), xy_u[ok], desc[ok],
                         xyz_map.astype(np.float32))

    with ThreadPoolExecutor(max_workers=max(1, min(workers, 8))) as pool:
        return list(pool.map(one, idx))


def _arrays(plan: _Plan, kfs: list[_Keyframe]) -> dict[str, np.ndarray]:
    """The map file's arrays of ``kfs`` (in row order)."""
    kfs = sorted(kfs, key=lambda kf: kf.row)
    sizes = np.array([len(kf.xy) for kf in kfs], np.int64)
    labs = [label_pose(plan.ds, kf.row) for kf in kfs]
    return {
        "kf_rows": np.array([kf.row for kf in kfs], np.int64),
        "kf_t_map_cam": np.array([plan.poses[kf.j] for kf in kfs], np.float64),
        "kf_label": np.array([(p.x, p.y, p.yaw) for p in labs], np.float64).reshape(-1, 3),
        "kf_global": np.array([kf.glob for kf in kfs], np.float32),
        "kf_start": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "kp": np.concatenate([kf.xy for kf in kfs]).astype(np.float32),
        "desc": np.concatenate([kf.desc for kf in kfs]),
        "xyz": np.concatenate([kf.xyz for kf in kfs]).astype(np.float32),
    }


def _meta(plan: _Plan, split_kind: str | None, first_row_size: tuple[int, int]
          ) -> dict[str, Any]:
    ds, k = plan.ds, plan.k
    w, h = plan.size if plan.size != (0, 0) else first_row_size
    intr: dict[str, Any] = {"fx": k[0], "fy": k[1], "cx": k[2], "cy": k[3]}
    if plan.distortion is not None:
        intr["distortion"] = [float(v) for v in plan.distortion]
    return {
        "dataset": {"path": str(Path(ds.root).resolve()), "manifest_sha256": ds.manifest_hash,
                    "labels_sha256": ds.manifest.get("labels_sha256")},
        "split_kind": split_kind,
        "rows": [int(r) for r in plan.rows],
        # what each row *is*: a re-import or rebuild of the same frames has new row numbers
        # or manifest bytes, not new frame hashes
        "frame_sha256": [str(h) for h in ds.frame_hashes()[plan.rows]],
        "config": to_plain(plan.cfg),
        "depth_source": plan.source,
        "features": plan.cfg.features,
        "intrinsics": intr,
        "image_size": [int(w), int(h)],
        "label_frame": plan.label_frame,
        "t_base_cam": None if plan.t_base_cam is None else np.asarray(plan.t_base_cam).tolist(),
        "built_utc": utc_now_iso(),
        "writer_version": VERSION,
    }


def build_map(dataset: Dataset, rows: np.ndarray, out: Path, *, config: MapConfig | None = None,
              split_kind: str | None = None, overwrite: bool = False,
              workers: int = 2, select_rows: np.ndarray | None = None,
              localizer: LocalizerConfig | None = None) -> MapInfo:
    """Build a map from ``rows`` (the fit rows of a split) of ``dataset`` into ``out``.

    With ``select_rows`` (the split's select rows, a subset of ``rows``) and
    ``config.calibration.enabled``, the gates are learnt first (:mod:`.calibrate`): a map of
    the other rows localizes the select rows with ``localizer``'s settings, then the select
    rows' keyframes join the final map.

    Raises:
        MapError: no intrinsics, no usable pose, unreadable images, an existing ``out``
            (without ``overwrite``), or no keyframe with enough 3D points.
    """
    t_start = time.monotonic()
    cfg = config or MapConfig()
    out = Path(out)
    check_map_out(out, overwrite)
    plan = _plan(dataset, rows, cfg)
    sel = np.intersect1d(np.asarray(select_rows if select_rows is not None else [], np.int64),
                         plan.rows)
    in_sel = np.isin(plan.rows, sel)
    train_j = [j for j in range(len(plan.rows)) if not in_sel[j]]
    sel_j = [j for j in range(len(plan.rows)) if in_sel[j]]
    # keyframes of the train rows first, then those the select rows add
    kf_train = [train_j[n] for n in select_keyframes([plan.poses[j] for j in train_j], cfg)]
    kf_sel = [sel_j[n] for n in select_keyframes([plan.poses[j] for j in sel_j], cfg,
                                                 taken=[plan.poses[j] for j in kf_train])]
    first = [kf for kf in _extract(plan, kf_train, workers) if kf is not None]
    added = [kf for kf in _extract(plan, kf_sel, workers) if kf is not None]
    if not first and not added:
        raise MapError(f"{plan.ds.root}: no keyframe had {cfg.min_points} features with 3D "
                       f"({plan.source}); the map would be empty")
    size = plan.size if plan.size != (0, 0) else _size_of(plan)
    meta = _meta(plan, split_kind, size)
    calibration: dict[str, Any] = {"status": "off", "reason": "map.calibration.enabled is "
                                   "false"} if not cfg.calibration.enabled else {}
    if cfg.calibration.enabled:
        if sel.size == 0 or not first:
            calibration = {"status": "conservative", "select_rows": int(sel.size),
                           "reason": "no select rows (the split has none, or --split all)"
                           if sel.size == 0 else "no train keyframe to calibrate against"}
        else:
            calibration = _calibrate(plan, first, meta, sel, localizer or LocalizerConfig(),
                                     workers)
    arrays = _arrays(plan, first + added)
    meta["calibration"] = calibration
    out.parent.mkdir(parents=True, exist_ok=True)
    sha = save_map(out, arrays, meta)
    info = MapInfo(out, sha, int(plan.rows.size), len(arrays["kf_rows"]), len(arrays["kp"]),
                   out.stat().st_size, plan.source, time.monotonic() - t_start, calibration)
    log.info("%s", info.describe())
    return info


def check_map_out(out: Path, overwrite: bool) -> None:
    """Refuse to write a map over anything but a map (or over a map without ``overwrite``)."""
    if out.is_dir():
        raise MapError(f"{out}: is a folder; name the map file to write")
    if not out.exists() and not out.is_symlink():
        check_output(out, what="the map", error=MapError)  # writable, before the work
        return
    if not overwrite:
        raise MapError(f"{out}: already exists (choose another --out or pass --overwrite)")
    if not out.is_file() or out.is_symlink() or not looks_like_map(out):
        raise MapError(f"{out}: exists and is not a youbotloc map; --overwrite replaces only a "
                       "map file")


def looks_like_map(path: Path) -> bool:
    """Is ``path`` a numpy archive with a map header (what ``--overwrite`` may replace)?"""
    try:
        with zipfile.ZipFile(path) as z:
            return "meta.npy" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def _size_of(plan: _Plan) -> tuple[int, int]:
    h, w = _read(plan.ds.image_path(int(plan.rows[0]))).shape[:2]
    return w, h


def _calibrate(plan: _Plan, first: list[_Keyframe], meta: dict[str, Any], sel: np.ndarray,
               lcfg: LocalizerConfig, workers: int) -> dict[str, Any]:
    """Learn the gates: the first map (``first``) localizes the select rows ``sel``."""
    arrays = _arrays(plan, first)
    ds = plan.ds
    truths = []
    for i in sel:
        g = ds.geometry(int(i))
        truths.append(cal_mod.Truth(label_pose(ds, int(i)),
                                    None if g.t_map_cam is None else np.asarray(g.t_map_cam)))
    mc = plan.cfg
    ext = Extractor(mc.features, lcfg.n_features, mc.grid,
                    (mc.fast_threshold, mc.min_fast_threshold), mc.normalize, mc.feature_params)
    feats = []
    for i in sel:  # each select row's features once, for every pass
        gray = _read(ds.image_path(int(i)))
        xy, desc = ext(gray)
        feats.append((xy, desc, global_descriptor(gray)))
    first_meta = dict(meta, rows=[int(r) for r in arrays["kf_rows"]], frame_sha256=None)

    def run(gates: Any, probe: bool) -> list[GeometricFix]:
        c = cal_mod.probe_config(lcfg) if probe else lcfg
        loc = MapLocalizer(arrays, first_meta, "first-map", c, gates=gates)
        return [loc.localize_features(xy, desc, glob) for xy, desc, glob in feats]

    rec = cal_mod.calibrate(run, [int(i) for i in sel], truths, mc.calibration,
                            arrays["kf_label"], len(first))
    for line in cal_mod.describe(rec):
        log.info("%s", line)
    return rec


def _points(plan: _Plan, i: int, j: int, gray: np.ndarray, xy: np.ndarray, xy_u: np.ndarray,
            desc: np.ndarray, stereo: points3d.StereoDepth | None, ext: Extractor,
            matcher: Any) -> np.ndarray:
    """Camera-frame 3D points of the keypoints ``xy`` (raw pixels; ``xy_u`` undistorted) of
    row ``i`` (the plan's ``j``-th), NaN where there is none."""
    ds, cfg, k, source = plan.ds, plan.cfg, plan.k, plan.source
    nan = np.full((len(xy), 3), np.nan)
    if len(xy) == 0:
        return nan
    g = ds.geometry(i)
    if source == "depth":
        if not g.depth:
            return nan
        d = np.asarray(read_image(ds.root / g.depth, "unchanged"))
        if d.dtype != np.uint16 or d.shape[:2] != gray.shape[:2]:
            raise MapError(f"{ds.root / g.depth}: not a 16-bit depth image of the frame's size")
        scale = ds.depth_scale_m
        assert scale is not None
        if plan.t_color_depth is not None:
            # the depth camera's image, moved into the colour camera's (pinhole) frame
            dm = points3d.register_depth(d.astype(np.float32) * np.float32(scale), k,
                                         plan.t_color_depth)
            return points3d.from_depth(d, scale, xy_u, k, cfg.min_depth_m, cfg.max_depth_m,
                                       cfg.depth_edge_rel, edge_px=cfg.depth_edge_px,
                                       depth_m=dm)
        return points3d.from_depth(d, scale, xy, k, cfg.min_depth_m, cfg.max_depth_m,
                                   cfg.depth_edge_rel, edge_px=cfg.depth_edge_px,
                                   xy_pinhole=xy_u)
    if source == "stereo":
        if not g.right:
            return nan
        right = _read(ds.root / g.right)
        if right.shape != gray.shape:
            raise MapError(f"{ds.root / g.right}: right eye size differs from the left")
        b = ds.stereo_baseline_m
        assert b is not None and stereo is not None
        return stereo.points(gray, right, xy_u, k, b, cfg.min_depth_m, cfg.max_depth_m)
    # mono: triangulate with the furthest of the next fit frames that is at most 0.6 m away
    # and looks the same way (more baseline, more parallax), at least 0.1 m away
    poses, rows = plan.poses, plan.rows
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
    pts = points3d.triangulate(xy_u[m[:, 0]], _undistort(plan, xy_b)[m[:, 1]], t_a,
                               poses[best_jj], plan.kmat, cfg.min_depth_m, cfg.max_depth_m)
    out = nan.copy()
    out[m[:, 0]] = pts
    return out
