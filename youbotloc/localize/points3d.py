"""3D points for keypoints: from a depth image, from the stereo right eye, or by two-view
triangulation against a posed neighbouring frame. Every function returns camera-frame points
``(N, 3)`` and a validity mask; invalid points are NaN."""

from __future__ import annotations

import cv2
import numpy as np


def undistort(xy: np.ndarray, kmat: np.ndarray, distortion: np.ndarray | None) -> np.ndarray:
    """Pixels of the pinhole camera ``kmat`` for raw image pixels ``xy`` seen through a lens
    with OpenCV ``distortion`` coefficients (``xy`` itself when there is none)."""
    if distortion is None or len(xy) == 0:
        return xy
    pts = cv2.undistortPoints(np.asarray(xy, np.float64).reshape(-1, 1, 2), kmat, distortion,
                              P=kmat)
    return pts.reshape(-1, 2).astype(np.float32)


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
               edge_rel: float = 0.05, *, edge_px: int = 1, xy_pinhole: np.ndarray | None = None,
               depth_m: np.ndarray | None = None) -> np.ndarray:
    """Points from a 16-bit depth image (or ``depth_m``, metres, float32), sampled at the
    pixels ``xy``; pixels on a depth edge (their ``2 edge_px + 1`` square neighbourhood,
    holes included, spreads over ``edge_rel`` of the depth) or without depth give NaN.
    ``xy_pinhole``: the same keypoints in the undistorted pinhole camera ``k`` (default
    ``xy``), whose rays the points lie on."""
    d = depth_m if depth_m is not None else depth_u16.astype(np.float32) * np.float32(scale_m)
    kern = np.ones((2 * edge_px + 1, 2 * edge_px + 1), np.uint8)
    hi = cv2.dilate(d, kern)
    d0 = np.where(d > 0, d, np.float32(np.inf))
    lo = cv2.erode(d0, kern)
    hole = cv2.dilate((d <= 0).astype(np.uint8), kern)  # next to a hole: an edge too
    z = _sample(d, xy).astype(np.float64)
    spread = _sample(hi, xy) - _sample(lo, xy)
    ok = (z >= min_m) & (z <= max_m) & (spread <= edge_rel * z) & (_sample(hole, xy) == 0)
    pts = backproject(xy if xy_pinhole is None else xy_pinhole, z, k)
    pts[~ok] = np.nan
    return pts


def register_depth(depth_m: np.ndarray, k: tuple[float, float, float, float],
                   t_color_depth: np.ndarray) -> np.ndarray:
    """A depth image (metres, float32) seen from the depth camera, moved into the colour
    camera ``t_color_depth`` away (both pinhole with intrinsics ``k``, the size of
    ``depth_m``): every depth pixel back-projected, transformed and projected, the nearest
    kept where several land on one pixel; 0 where none does."""
    h, w = depth_m.shape[:2]
    fx, fy, cx, cy = k
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    p = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    q = p @ t_color_depth[:3, :3].T + t_color_depth[:3, 3]
    front = q[:, 2] > 1e-6
    q = q[front]
    uu = np.rint(q[:, 0] * fx / q[:, 2] + cx).astype(np.int64)
    vv = np.rint(q[:, 1] * fy / q[:, 2] + cy).astype(np.int64)
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    uu, vv, zz = uu[inside], vv[inside], q[inside, 2]
    order = np.argsort(-zz, kind="stable")  # far first: the nearest is written last
    out = np.zeros((h, w), np.float32)
    out[vv[order], uu[order]] = zz[order]
    # one-pixel cracks the forward warp leaves on stretched surfaces: the nearest neighbour
    none = np.float32(1e9)  # not inf: OpenCV's erode border is FLT_MAX, which isfinite keeps
    near = cv2.erode(np.where(out > 0, out, none), np.ones((3, 3), np.uint8))
    crack = (out == 0) & (near < none)
    out[crack] = near[crack]
    return out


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
