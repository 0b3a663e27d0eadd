"""Localizing dataset rows with a map, and the geometric statistics of the answers."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from youbotloc.dataset.format import Dataset
from youbotloc.images import read_image
from youbotloc.localize.api import REJECT_REASONS, GeometricFix
from youbotloc.localize.errors import MapError
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.types import Pose2D

#: a fix further off than this is a wrong fix
WRONG_FIX_M = 0.3


def check_rows(localizer: MapLocalizer, ds: Dataset, rows: np.ndarray) -> None:
    """Refuse (:class:`MapError`) a map built from any frame of ``rows``: frames are known by
    their content hashes (the map header keeps those of its rows, under the map's hash), so a
    re-import or a rebuild of the same frames is caught whatever its rows or manifest say."""
    rows = np.asarray(rows, np.int64)
    built = localizer.frame_hashes
    if built is not None:
        scored = ds.frame_hashes()[rows]
        hit = np.flatnonzero(np.isin(scored, built))
        if hit.size:
            raise MapError(f"map {localizer.path}: built from {hit.size} of the frames it would "
                           f"be scored on (e.g. row {int(rows[hit[0]])}, "
                           f"{ds.image_path(int(rows[hit[0]])).name}); rebuild it from the "
                           "split's fit rows")
        return
    if localizer.dataset_sha256 and localizer.dataset_sha256 != ds.manifest_hash:
        return
    overlap = np.intersect1d(localizer.rows, rows)
    if overlap.size:
        raise MapError(f"map {localizer.path}: built from {overlap.size} of the rows it would "
                       f"be scored on (e.g. row {int(overlap[0])}); rebuild it from the split's "
                       "fit rows")


def localize_rows(localizer: MapLocalizer, ds: Dataset, rows: np.ndarray, *,
                  priors: Sequence[Pose2D | None] | None = None) -> list[GeometricFix]:
    """One :class:`GeometricFix` per row of ``ds`` (in order). Refuses a map that was built
    from any of these rows of this dataset."""
    rows = np.asarray(rows, np.int64).reshape(-1)
    if priors is not None and len(priors) != len(rows):
        raise MapError(f"localize_rows: {len(priors)} priors for {len(rows)} rows")
    check_rows(localizer, ds, rows)
    out: list[GeometricFix] = []
    for n, i in enumerate(rows):
        img = np.asarray(read_image(ds.image_path(int(i)), "color"))
        out.append(localizer.localize(img, prior=None if priors is None else priors[n]))
    return out


def fix_stats(fixes: list[GeometricFix], truth: np.ndarray) -> dict[str, Any]:
    """Statistics of accepted fixes against ``truth`` (N, 3: x_m, y_m, yaw_deg).

    ``accepted`` is scored with :func:`youbotloc.model.metrics.summarise`; shares within
    5 cm / 5 deg and 3 cm / 1 deg are of ALL frames (a rejected frame is not within);
    ``wrong_fixes`` counts accepted fixes more than 0.3 m off.
    """
    from youbotloc.model.metrics import position_error_m, summarise, yaw_error_deg

    truth = np.asarray(truth, np.float64).reshape(-1, 3)
    n = len(fixes)
    acc = np.array([f.accepted for f in fixes], bool)
    pred = np.array([(f.pose.x, f.pose.y, np.degrees(f.pose.yaw)) if f.pose is not None
                     else (np.nan, np.nan, np.nan) for f in fixes], np.float64).reshape(-1, 3)
    pos = position_error_m(pred[acc, :2], truth[acc, :2])
    yaw = yaw_error_deg(pred[acc, 2], truth[acc, 2])
    reasons = Counter(f.reason for f in fixes if not f.accepted)
    within = {}
    for m, d in ((0.05, 5.0), (0.03, 1.0)):
        ok = np.zeros(n, bool)
        ok[np.flatnonzero(acc)] = (pos <= m) & (yaw <= d)
        within[f"within_{round(m * 100)}cm_{d:g}deg"] = float(ok.mean()) if n else 0.0
    p95 = {"position_m": float(np.percentile(pos, 95)) if pos.size else float("nan"),
           "yaw_deg": float(np.percentile(yaw, 95)) if yaw.size else float("nan")}
    ms = np.array([f.compute_ms for f in fixes], np.float64)
    # the single-frame answer: the fix, else the fallback (retrieval or prior)
    fb = np.array([(f.fallback.x, f.fallback.y, np.degrees(f.fallback.yaw))
                   if (not f.accepted and f.fallback is not None) else (np.nan,) * 3
                   for f in fixes], np.float64).reshape(-1, 3)
    has_fb = np.all(np.isfinite(fb), axis=1)
    pub = np.where(acc[:, None], pred, fb)
    has_pub = acc | has_fb
    fb_pos = position_error_m(fb[has_fb, :2], truth[has_fb, :2])
    fb_yaw = yaw_error_deg(fb[has_fb, 2], truth[has_fb, 2])
    pub_pos = position_error_m(pub[has_pub, :2], truth[has_pub, :2])
    pub_yaw = yaw_error_deg(pub[has_pub, 2], truth[has_pub, 2])
    sources = Counter(f.fallback_source for f in fixes if not f.accepted and f.fallback)
    return {
        "frames": n, "accepted": int(acc.sum()),
        "rejected": {r: int(reasons.get(r, 0)) for r in REJECT_REASONS if reasons.get(r)},
        "rejection_rate": float(1.0 - acc.mean()) if n else 0.0,
        "wrong_fixes": int(np.sum(pos > WRONG_FIX_M)),
        "wrong_fix_rate": float(np.sum(pos > WRONG_FIX_M) / n) if n else 0.0,
        "accepted_errors": summarise(pos, yaw), "p95": p95, **within,
        "inliers_median": float(np.median([f.inliers for f in fixes if f.accepted]))
        if acc.any() else 0.0,
        "compute_ms_median": float(np.median(ms)) if n else float("nan"),
        "compute_ms_p95": float(np.percentile(ms, 95)) if n else float("nan"),
        "fallback": {"frames": int(has_fb.sum()), "sources": dict(sources),
                     "errors": summarise(fb_pos, fb_yaw)},
        "published": {"frames": int(has_pub.sum()), "errors": summarise(pub_pos, pub_yaw)},
    }


def format_stats(s: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    e = s.get("accepted_errors", {})
    lines = [f"frames {s['frames']}, accepted {s['accepted']} "
             f"({100 * (1 - s['rejection_rate']):.1f} %), wrong fixes (> {WRONG_FIX_M} m) "
             f"accepted: {s['wrong_fixes']} ({100 * s['wrong_fix_rate']:.2f} %)"]
    if "position_m" in e:
        p, y = e["position_m"], e["yaw_deg"]
        lines.append(f"accepted fixes: position mean {p['mean']:.4f} m, median "
                     f"{p['median']:.4f} m, p95 {s['p95']['position_m']:.4f} m; yaw mean "
                     f"{y['mean']:.3f} deg, median {y['median']:.3f} deg, p95 "
                     f"{s['p95']['yaw_deg']:.3f} deg")
    lines.append(f"share of all frames within 5 cm / 5 deg: {100 * s['within_5cm_5deg']:.1f} %, "
                 f"within 3 cm / 1 deg: {100 * s['within_3cm_1deg']:.1f} %")
    rej = ", ".join(f"{k} {v}" for k, v in s["rejected"].items()) or "none"
    lines.append(f"rejections by reason: {rej}")
    fb, pub = s.get("fallback") or {}, s.get("published") or {}
    fe, pe = fb.get("errors") or {}, pub.get("errors") or {}
    if fb.get("frames") and "position_m" in fe:
        src = ", ".join(f"{k} {v}" for k, v in fb["sources"].items())
        lines.append(f"fallback on {fb['frames']} rejected frames ({src}): position mean "
                     f"{fe['position_m']['mean']:.4f} m, yaw mean {fe['yaw_deg']['mean']:.3f} deg")
    if pub.get("frames") and "position_m" in pe:
        lines.append(f"published single-frame pose (fix, else fallback) on {pub['frames']} of "
                     f"{s['frames']} frames: position mean {pe['position_m']['mean']:.4f} m, "
                     f"median {pe['position_m']['median']:.4f} m; yaw mean "
                     f"{pe['yaw_deg']['mean']:.3f} deg")
    lines.append(f"median inliers {s['inliers_median']:.0f}, compute per query median "
                 f"{s['compute_ms_median']:.1f} ms, p95 {s['compute_ms_p95']:.1f} ms")
    return "\n".join(lines)
