"""PnP + RANSAC, refinement on the inliers, and the covariance of the planar pose.

The pose is solved as ``T_cam_map`` (OpenCV's ``rvec, tvec``: map points into the camera) and
reported as ``T_map_cam``. The covariance of ``(rvec, tvec)`` is ``s^2 (J^T J)^-1`` from the
reprojection Jacobian of the inliers, ``s^2`` the residual variance per coordinate; it is
propagated to the planar pose (camera or base) through a numerical Jacobian of the planar
conversion.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from youbotloc.geometry import wrap_angle
from youbotloc.types import Pose2D


@dataclass
class PnPResult:
    """One solved candidate (``ok`` false: no pose; ``reason`` says why)."""

    ok: bool
    reason: str | None = None
    rvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    inlier_idx: np.ndarray | None = None
    reproj_px: float = float("nan")
    cov6: np.ndarray | None = None
    cells: float = 0.0  # share of an 8 x 5 image grid holding at least one inlier

    @property
    def inliers(self) -> int:
        return 0 if self.inlier_idx is None else int(self.inlier_idx.size)

    @property
    def t_map_cam(self) -> np.ndarray:
        assert self.rvec is not None and self.tvec is not None
        return t_map_cam_of(self.rvec, self.tvec)


def t_map_cam_of(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """``T_map_cam`` from OpenCV's ``(rvec, tvec)`` of ``T_cam_map``."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    t = np.eye(4)
    t[:3, :3] = r.T
    t[:3, 3] = -r.T @ np.asarray(tvec, np.float64).reshape(3)
    return t


def solve(obj: np.ndarray, img: np.ndarray, k: np.ndarray, *, ransac_px: float,
          iters: int, method: str = "ap3p", min_inliers: int = 6) -> PnPResult:
    """RANSAC PnP on ``obj`` (N, 3) map points and ``img`` (N, 2) pixels, then Levenberg-
    Marquardt on the inliers, re-selection of inliers at the refined pose and a second
    refinement. ``reason`` on failure: ``too_few_inliers``, ``degenerate``, ``non_finite``."""
    obj = np.ascontiguousarray(obj, np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(img, np.float64).reshape(-1, 2)
    if len(obj) < 6:
        return PnPResult(False, "too_few_inliers")
    if _degenerate(obj, img):
        return PnPResult(False, "degenerate")
    flags = {"ap3p": cv2.SOLVEPNP_AP3P, "sqpnp": cv2.SOLVEPNP_SQPNP,
             "epnp": cv2.SOLVEPNP_EPNP, "magsac": cv2.USAC_MAGSAC}[method]
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj, img, k, None, iterationsCount=int(iters), reprojectionError=ransac_px,
            confidence=0.999, flags=flags)
    except cv2.error:
        return PnPResult(False, "degenerate")
    if not ok or inl is None or len(inl) < min(min_inliers, 6):
        return PnPResult(False, "too_few_inliers")
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return PnPResult(False, "non_finite")
    idx = np.asarray(inl, np.int64).reshape(-1)
    for _ in range(2):
        if idx.size < 6:
            return PnPResult(False, "too_few_inliers")
        rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], k, None, rvec, tvec)
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            return PnPResult(False, "non_finite")
        err = _reproj(obj, img, k, rvec, tvec)
        idx = np.flatnonzero(err < ransac_px)
    if idx.size < 6:
        return PnPResult(False, "too_few_inliers")
    if _degenerate(obj[idx], img[idx]):
        return PnPResult(False, "degenerate")
    proj, jac = cv2.projectPoints(obj[idx], rvec, tvec, k, None)
    res = (proj.reshape(-1, 2) - img[idx]).reshape(-1)
    rms = float(np.sqrt(np.mean(res ** 2)))
    j = jac[:, :6]
    dof = max(1, res.size - 6)
    s2 = float(res @ res) / dof
    jtj = j.T @ j
    if not np.all(np.isfinite(jtj)) or np.linalg.cond(jtj) > 1e14:
        return PnPResult(False, "degenerate")
    cov6 = s2 * np.linalg.inv(jtj)
    return PnPResult(True, None, rvec.reshape(3), tvec.reshape(3), idx, rms, cov6,
                     grid_coverage(img[idx], k))


def grid_coverage(uv: np.ndarray, k: np.ndarray, grid: tuple[int, int] = (8, 5)) -> float:
    """Share of the cells of a ``grid`` over the image (size from the principal point) that
    hold at least one of the pixels ``uv``: matches on one poster cover few cells."""
    w, h = 2 * k[0, 2] + 1, 2 * k[1, 2] + 1
    cx = np.clip((uv[:, 0] * grid[0] / w).astype(np.int64), 0, grid[0] - 1)
    cy = np.clip((uv[:, 1] * grid[1] / h).astype(np.int64), 0, grid[1] - 1)
    return float(np.unique(cy * grid[0] + cx).size) / (grid[0] * grid[1])


def _reproj(obj: np.ndarray, img: np.ndarray, k: np.ndarray, rvec: np.ndarray,
            tvec: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    err = np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)
    # points behind the camera are never inliers
    r, _ = cv2.Rodrigues(rvec)
    z = obj @ r[2] + float(np.asarray(tvec).reshape(3)[2])
    err[z <= 0] = np.inf
    return err


def _degenerate(obj: np.ndarray, img: np.ndarray) -> bool:
    """Points that cannot fix a pose: all on one image line or in one spot, or 3D points on
    a line."""
    if len(obj) < 4:
        return True
    for pts in (img - img.mean(axis=0), obj - obj.mean(axis=0)):
        sv = np.linalg.svd(pts, compute_uv=False)
        if sv[0] < 1e-9 or sv[1] < 1e-3 * sv[0]:
            return True
    return False


def planar_cov(rvec: np.ndarray, tvec: np.ndarray, cov6: np.ndarray,
               to_planar: Callable[[np.ndarray], Pose2D], eps: float = 1e-6) -> np.ndarray:
    """3x3 covariance of ``to_planar(T_map_cam)`` given the 6x6 covariance of
    ``(rvec, tvec)``: first-order propagation through central differences."""
    p0 = np.concatenate([np.asarray(rvec, np.float64).reshape(3),
                         np.asarray(tvec, np.float64).reshape(3)])
    a = np.empty((3, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        hi = to_planar(t_map_cam_of(p0[:3] + d[:3], p0[3:] + d[3:]))
        lo = to_planar(t_map_cam_of(p0[:3] - d[:3], p0[3:] - d[3:]))
        a[:, i] = (hi.x - lo.x, hi.y - lo.y, wrap_angle(hi.yaw - lo.yaw))
    a /= 2 * eps
    c = a @ cov6 @ a.T
    return 0.5 * (c + c.T)


def pose_distance(a: Pose2D, b: Pose2D) -> tuple[float, float]:
    """(metres, radians) between two planar poses."""
    return math.hypot(a.x - b.x, a.y - b.y), abs(wrap_angle(a.yaw - b.yaw))
