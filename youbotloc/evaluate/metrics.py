"""Error statistics and the nearest-neighbour lookup baseline (numpy and cv2).

The per-frame errors are :func:`youbotloc.geometry.position_error_m` (thesis eq. 4.2) and
:func:`youbotloc.geometry.yaw_error_deg` (eq. 4.3, 4.4), below both the training loop and this
package; here they are summarised over many frames.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from youbotloc.geometry import position_error_m, yaw_error_deg

#: (within_m, within_deg) thresholds reported as shares of frames
THRESHOLDS = ((0.05, 2.0), (0.05, 5.0), (0.10, 5.0))
#: percentiles reported for both errors
PERCENTILES = (50, 90, 95, 99)
THUMB_SIZE = (32, 24)


def pose_errors(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and yaw (deg) errors per row of (N, 3: x_m, y_m, yaw_deg) poses; NaN where
    the prediction or the truth is not finite."""
    with np.errstate(invalid="ignore"):
        return position_error_m(pred[:, :2], truth[:, :2]), yaw_error_deg(pred[:, 2],
                                                                          truth[:, 2])


def summarise(pos_err_m: np.ndarray, yaw_err_deg: np.ndarray) -> dict[str, Any]:
    """Mean, median, std and 50/90/95/99th percentiles of both errors, and the shares of
    frames within 5 cm and 2 deg, 5 cm and 5 deg, 10 cm and 5 deg.

    Only frames whose two errors are finite are scored; the others are counted in
    ``non_finite`` (never averaged), so the summary holds no NaN.
    """
    p = np.asarray(pos_err_m, np.float64).reshape(-1)
    y = np.asarray(yaw_err_deg, np.float64).reshape(-1)
    ok = np.isfinite(p) & np.isfinite(y)
    out: dict[str, Any] = {"frames": int(ok.sum())}
    if not ok.all():
        out["non_finite"] = int((~ok).sum())
        p, y = p[ok], y[ok]
    if p.size == 0:
        return out
    for name, e in (("position_m", p), ("yaw_deg", y)):
        out[name] = {"mean": float(e.mean()), "median": float(np.median(e)),
                     "std": float(e.std()),
                     **{f"p{q}": float(np.percentile(e, q)) for q in PERCENTILES}}
    for m, d in THRESHOLDS:
        out[f"within_{round(m * 100)}cm_{d:g}deg"] = float(np.mean((p <= m) & (y <= d)))
    return out


def thumbnails(rgb_u8: np.ndarray, size: tuple[int, int] = THUMB_SIZE) -> np.ndarray:
    """(N, H, W, 3) RGB uint8 -> (N, w*h) grey thumbnails, zero-mean, unit-norm (float32)."""
    out = np.empty((len(rgb_u8), size[0] * size[1]), np.float32)
    for i, im in enumerate(rgb_u8):
        g = cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY)
        out[i] = cv2.resize(g, size, interpolation=cv2.INTER_AREA).reshape(-1)
    return unit_rows(out)


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows centred and scaled to unit length (cosine similarity = dot product)."""
    v = np.asarray(v, np.float32)
    v = v - v.mean(axis=1, keepdims=True)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.maximum(n, 1e-8)


def nearest(db: np.ndarray, query: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Index into ``db`` of the most similar row (largest dot product) for each query row."""
    idx = np.empty(len(query), np.int64)
    for s in range(0, len(query), chunk):
        idx[s:s + chunk] = np.argmax(query[s:s + chunk] @ db.T, axis=1)
    return idx


def lookup_baseline(db_vecs: np.ndarray, db_pose: np.ndarray, query_vecs: np.ndarray
                    ) -> np.ndarray:
    """Pose (N, 3: x_m, y_m, yaw_deg) of the nearest database frame for each query."""
    return np.asarray(db_pose)[nearest(db_vecs, query_vecs)]
