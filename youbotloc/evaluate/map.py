"""Scoring the map: localizing dataset rows with it, the geometric statistics of the answers
(``map localize``), and the geometric and fused rows of ``evaluate --map``."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.parse import to_plain
from youbotloc.dataset.format import Dataset
from youbotloc.errors import UsageError
from youbotloc.evaluate.metrics import THRESHOLDS, pose_errors, summarise
from youbotloc.geometry import position_error_m, yaw_error_deg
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

    ``accepted`` is scored with :func:`youbotloc.evaluate.metrics.summarise`; shares within
    5 cm / 5 deg and 3 cm / 1 deg are of ALL frames (a rejected frame is not within);
    ``wrong_fixes`` counts accepted fixes more than 0.3 m off.
    """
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


def open_map(map_path: str | Path, ds: Dataset, rows: np.ndarray,
             loc_cfg: Any = None) -> MapLocalizer:
    """The map's localizer, refused (one line) when it was built from any scored row or
    locates another frame than the labels."""
    loc = MapLocalizer.open(map_path, config=loc_cfg)
    try:
        # the map records the dataset rows it was built from (``rows``): none may be scored
        check_rows(loc, ds, rows)
        want = str(ds.manifest.get("label_frame") or "camera")
        if str(loc.label_frame) != want:
            raise UsageError(f"map {map_path} locates the {loc.label_frame} but the dataset's "
                             f"labels are {want} poses")
    except BaseException:
        loc.close()
        raise
    return loc


def choose_fallback(want: str, candidates: dict[str, float | None]) -> str | None:
    """The fallback source of frames without a fix: ``want`` when it is at hand, else (for
    ``auto``) the one with the smallest mean position error on the select rows
    (``candidates``: source -> that error, None where unmeasured)."""
    have = {k: v for k, v in candidates.items() if v is not None and math.isfinite(v)}
    if want == "none":
        return None
    if want != "auto":
        return want if want in candidates else None
    return min(have, key=lambda k: have[k]) if have else None


@dataclass
class MapScore:
    """The map's rows of an evaluation: (N, 3) geometric and fused poses (NaN where there is
    none), the fixes, and the report's ``map``, ``fallback`` and ``methods`` sections."""

    geo: np.ndarray
    fixes: list[GeometricFix]
    fused: np.ndarray
    report: dict[str, Any]


def _fixes_as_poses(fixes: list[GeometricFix]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) accepted fixes and retrieval fallbacks (x_m, y_m, yaw_deg; NaN where none), and
    which fixes were accepted with a finite pose."""
    n = len(fixes)
    geo = np.full((n, 3), np.nan)
    retr = np.full((n, 3), np.nan)
    acc = np.zeros(n, bool)
    for i, f in enumerate(fixes):
        p = f.pose
        if f.accepted and p is not None and all(math.isfinite(v) for v in (p.x, p.y, p.yaw)):
            geo[i] = (p.x, p.y, math.degrees(p.yaw))
            acc[i] = True
        elif f.fallback is not None and f.fallback_source == "retrieval":
            retr[i] = (f.fallback.x, f.fallback.y, math.degrees(f.fallback.yaw))
    return geo, retr, acc


def _select_errors(localizer: MapLocalizer, ds: Dataset, select_rows: np.ndarray,
                   cnn_select: np.ndarray | None) -> dict[str, float | None]:
    """Mean position error of each fallback source on the select rows (None: unmeasured)."""
    sel_err: dict[str, float | None] = {"cnn": None, "retrieval": None}
    if cnn_select is not None and select_rows.size:
        lab = ds.labels
        t_sel = np.stack([lab["x_m"][select_rows], lab["y_m"][select_rows],
                          lab["yaw_deg"][select_rows]], axis=1)
        cp, _cy = pose_errors(cnn_select, t_sel)
        sel_err["cnn"] = float(np.nanmean(cp)) if np.isfinite(cp).any() else None
    fb_rec = ((localizer.calibration.get("fallback") or {}).get("retrieval") or {})
    if fb_rec.get("rows"):
        sel_err["retrieval"] = float(fb_rec["mean_m"])
    return sel_err


def score_map(localizer: MapLocalizer, ds: Dataset, map_path: str | Path, rows: np.ndarray,
              truth: np.ndarray, cnn: np.ndarray, cnn_summary: dict[str, Any],
              lookup_summary: dict[str, Any] | None, select_rows: np.ndarray,
              cnn_select: np.ndarray | None) -> MapScore:
    """Geometric fixes on ``rows``, the published single-frame pose (the accepted fix, else
    the fallback chosen on the select rows) and the rejection counts.

    Args:
        truth, cnn: (N, 3) poses of ``rows``: the labels and the CNN's answers.
        cnn_summary, lookup_summary: the report's rows for the CNN and the thumbnail lookup.
        select_rows, cnn_select: the split's select rows and the CNN's answers there (which
            fallback did best).
    """
    fixes = localize_rows(localizer, ds, rows)
    n = len(rows)
    geo, retr, acc = _fixes_as_poses(fixes)
    # the fallback: whichever source did best on the select rows
    sel_err = _select_errors(localizer, ds, select_rows, cnn_select)
    want = str(localizer.config.fallback)
    source = choose_fallback(want, sel_err)
    fb = {"cnn": cnn, "retrieval": retr}.get(source or "", np.full((n, 3), np.nan))
    fused = np.where(acc[:, None], geo, fb)
    reasons = Counter(str(f.reason or "non_finite") for f, a in zip(fixes, acc) if not a)
    gp, gy = pose_errors(geo, truth)
    fp, fy = pose_errors(fused, truth)
    bp, by = pose_errors(np.where(acc[:, None], np.nan, fb), truth)
    r: dict[str, Any] = {}
    r["map"] = {"file": str(map_path), "sha256": localizer.sha256,
                "frames": n, "accepted": int(acc.sum()),
                "rejected": {k: int(reasons[k]) for k in (*REJECT_REASONS,
                                                          *sorted(set(reasons) -
                                                                  set(REJECT_REASONS)))
                             if reasons.get(k)},
                "gates": to_plain(localizer.gates),
                "gates_set_by_config": localizer.config.overrides(),
                "calibration": localizer.calibration}
    r["fallback"] = {"asked": want, "source": source, "select_mean_m": sel_err,
                     "frames": int((~acc).sum()) if source else 0,
                     "errors": summarise(bp[~acc], by[~acc])}
    ok_geo = (np.where(acc, gp, np.nan), np.where(acc, gy, np.nan))
    geo_summary = summarise(gp[acc], gy[acc])
    # shares within thresholds of ALL frames: a rejected frame is not within
    for m, d in THRESHOLDS:
        key = f"within_{round(m * 100)}cm_{d:g}deg"
        with np.errstate(invalid="ignore"):
            geo_summary[key] = float(np.mean((ok_geo[0] <= m) & (ok_geo[1] <= d))) if n else 0.0
    r["methods"] = {"cnn": cnn_summary, "geometric": geo_summary,
                    "fused": summarise(fp, fy),
                    "lookup": lookup_summary if lookup_summary is not None else {"frames": 0}}
    return MapScore(geo, fixes, fused, r)
