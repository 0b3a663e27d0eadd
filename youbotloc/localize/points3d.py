"""3D points for keypoints: from a depth image, from the stereo right eye, or by two-view
triangulation against a posed neighbouring frame. Every function returns camera-frame points
``(N, 3)`` and a validity mask; invalid points are NaN."""

from __future__ import annotations

import cv2
import numpy as np


def backproject(xy: np.ndarray, z: np.ndarray, k: tuple[float, float, float, float]
                ) -> np.ndarray:
    """Camera-frame points of pixels ``xy`` at depths ``z``."""
    fx, fy, cx, cy = k
    return np.stack([(xy[:, 0] - cx) * z / fx, (xy[:, 1] - cy) * z / fy, z], axis=1)


def _sample(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    u = np.clip(np.rint(xy[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.rint(xy[:, 1]).astype(np.int64), 0, h - 1)
    return img[v, u]


def from_depth(depth_u16: np.ndarray, scale_m: float, xy: np.ndarray,
               k: tuple[float, float, float, float], min_m: float, max_m: float,
               edge_rel: float = 0.05) -> np.ndarray:
    """Points from a 16-bit depth image; pixels on a depth edge (3x3 neighbourhood spread
    over ``edge_rel`` of the depth) or without depth give NaN."""
    d = depth_u16.astype(np.float32) * np.float32(scale_m)
    kern = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(d, kern)
    d0 = np.where(d > 0, d, np.float32(np.inf))
    lo = cv2.erode(d0, kern)
    z = _sample(d, xy).astype(np.float64)
    spread = _sample(hi, xy) - _sample(lo, xy)
    ok = (z >= min_m) & (z <= max_m) & (spread <= edge_rel * z)
    pts = backproject(xy, z, k)
    pts[~ok] = np.nan
    return pts


class StereoDepth:
    """SGBM disparity on a rectified pair, with SGBM's own left-right consistency check
    (``disp12MaxDiff``: the right-to-left disparity must agree within ``lr_check_px``)."""

    def __init__(self, disparities: int = 144, block: int = 5, lr_check_px: float = 1.0) -> None:
        self._sgbm = cv2.StereoSGBM_create(  # type: ignore[attr-defined]
            minDisparity=0, numDisparities=disparities, blockSize=block,
            P1=8 * block * block, P2=32 * block * block,
            disp12MaxDiff=max(1, int(round(lr_check_px))),
            uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Left-eye disparity in pixels (float32); NaN where there is no consistent match."""
        d = self._sgbm.compute(left, right).astype(np.float32) / 16.0
        return np.where(d > 0, d, np.float32(np.nan))

    def points(self, left: np.ndarray, right: np.ndarray, xy: np.ndarray,
               k: tuple[float, float, float, float], baseline_m: float, min_m: float,
               max_m: float) -> np.ndarray:
        disp = _sample(self.disparity(left, right), xy).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = k[0] * baseline_m / disp
        ok = np.isfinite(z) & (z >= min_m) & (z <= max_m)
        pts = backproject(xy, np.where(ok, z, 0.0), k)
        pts[~ok] = np.nan
        return pts


def triangulate(xy_a: np.ndarray, xy_b: np.ndarray, t_map_a: np.ndarray, t_map_b: np.ndarray,
                kmat: np.ndarray, min_m: float, max_m: float, max_px: float = 2.0,
                min_parallax_deg: float = 1.0) -> np.ndarray:
    """Points (in camera ``a``'s frame) of matched pixels seen from two posed cameras; NaN
    where the ray parallax is too small, a point is behind a camera or reprojects badly."""
    t_ab = np.linalg.inv(t_map_a) @ t_map_b          # camera b in camera a
    t_ba = np.linalg.inv(t_ab)                        # a's frame into b's
    pa = kmat @ np.eye(3, 4)
    pb = kmat @ t_ba[:3]
    x4 = cv2.triangulatePoints(pa, pb, xy_a.T.astype(np.float64), xy_b.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        pts = (x4[:3] / x4[3]).T
    pb_pts = pts @ t_ba[:3, :3].T + t_ba[:3, 3]
    ok = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] >= min_m) & (pts[:, 2] <= max_m)
    ok &= pb_pts[:, 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, xy in ((pts, xy_a), (pb_pts, xy_b)):
            uv = p @ kmat.T
            uv = uv[:, :2] / uv[:, 2:3]
            ok &= np.linalg.norm(uv - xy, axis=1) <= max_px
        ra = pts / np.linalg.norm(pts, axis=1, keepdims=True)
        rb = pts - t_ab[:3, 3]
        rb /= np.linalg.norm(rb, axis=1, keepdims=True)
        cosang = np.sum(ra * rb, axis=1)
    ok &= cosang <= np.cos(np.radians(min_parallax_deg))
    pts[~ok] = np.nan
    return pts
