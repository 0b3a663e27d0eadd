"""Synthetic maps with known 3D points and descriptors, and exact cameras looking at them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from youbotloc.config.parse import to_plain
from youbotloc.geometry import planar_to_matrix
from youbotloc.localize.config import MapConfig
from youbotloc.localize.features import THUMB
from youbotloc.localize.mapfile import save_map

W, H = 672, 376
FX = FY = 336.0
CX, CY = 335.5, 187.5
K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])
#: the optical frame of a camera looking along the map's +x (z forward, x right, y down)
R_BASE_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera(x: float, y: float, yaw: float, z: float = 0.4) -> np.ndarray:
    """``T_map_cam`` of a level camera at (x, y, z) heading ``yaw``."""
    t = planar_to_matrix(x, y, yaw, z)
    t[:3, :3] = t[:3, :3] @ R_BASE_OPT
    return t


def project(t_map_cam: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of map points seen by the camera, and which are in view."""
    t_cm = np.linalg.inv(t_map_cam)
    pc = pts @ t_cm[:3, :3].T + t_cm[:3, 3]
    uv = pc @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    ok = (pc[:, 2] > 0.2) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return uv, ok


def random_points(rng: np.random.Generator, n: int, centre: tuple[float, float]) -> np.ndarray:
    """Points on walls and boxes around ``centre``: 1.5 to 6 m ahead of a camera there."""
    d = rng.uniform(1.5, 6.0, n)
    a = rng.uniform(-0.7, 0.7, n)
    return np.stack([centre[0] + d * np.cos(a), centre[1] + d * np.sin(a),
                     rng.uniform(0.0, 1.5, n)], axis=1)


def gmap(seed: int) -> np.ndarray:
    """A distinct retrieval map per place."""
    r = np.random.default_rng(seed)
    return r.uniform(0.5, 1.5, 2 * THUMB[0] * THUMB[1]).astype(np.float32)


def write_map(path: Path, keyframes: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]],
              *, label_frame: str = "camera", t_base_cam: np.ndarray | None = None,
              rows: list[int] | None = None, dataset_sha: str = "synthetic",
              distortion: list[float] | None = None,
              calibration: dict | None = None) -> str:
    """A map file from ``(T_map_cam, points (N, 3), descriptors (N, 32), gmap seed)`` per
    keyframe; the keypoints are the points' projections."""
    from youbotloc.geometry import camera_planar

    kps, descs, xyzs, ts, labs, glob = [], [], [], [], [], []
    for t, pts, desc, seed in keyframes:
        uv, ok = project(t, pts)
        kps.append(uv[ok].astype(np.float32))
        descs.append(desc[ok])
        xyzs.append(pts[ok].astype(np.float32))
        ts.append(t)
        p = camera_planar(t)
        labs.append((p.x, p.y, p.yaw))
        glob.append(gmap(seed))
    sizes = [len(k) for k in kps]
    arrays = {
        "kf_rows": np.arange(len(ts), dtype=np.int64),
        "kf_t_map_cam": np.array(ts), "kf_label": np.array(labs, np.float64),
        "kf_global": np.array(glob, np.float32),
        "kf_start": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "kp": np.concatenate(kps), "desc": np.concatenate(descs),
        "xyz": np.concatenate(xyzs),
    }
    meta = {"dataset": {"path": "synthetic", "manifest_sha256": dataset_sha},
            "split_kind": "time_block",
            "rows": rows if rows is not None else list(range(len(ts))),
            "config": to_plain(MapConfig()), "depth_source": "depth", "features": "orb",
            "intrinsics": {"fx": FX, "fy": FY, "cx": CX, "cy": CY}, "image_size": [W, H],
            "label_frame": label_frame,
            "t_base_cam": None if t_base_cam is None else t_base_cam.tolist()}
    if distortion is not None:
        meta["intrinsics"]["distortion"] = list(distortion)
    if calibration is not None:
        meta["calibration"] = calibration
    return save_map(path, arrays, meta)


def descriptors(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.integers(0, 256, (n, 32), dtype=np.uint8)


def flip_bits(rng: np.random.Generator, desc: np.ndarray, bits: int) -> np.ndarray:
    """Descriptors with ``bits`` random bits changed (a query's view of the same feature)."""
    out = np.unpackbits(desc, axis=1)
    for row in out:
        row[rng.choice(256, bits, replace=False)] ^= 1
    return np.packbits(out, axis=1)


def angle_deg(a: float) -> float:
    return abs(math.degrees(math.atan2(math.sin(a), math.cos(a))))
