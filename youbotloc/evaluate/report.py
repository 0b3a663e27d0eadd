"""What an evaluation produced, and its files: ``report.json`` (no NaN), ``predictions.csv``
and the plots, and the lines printed on the terminal."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.dataset.format import Dataset
from youbotloc.dataset.plot import require_matplotlib
from youbotloc.errors import UsageError
from youbotloc.evaluate.metrics import pose_errors
from youbotloc.files import atomic_path
from youbotloc.localize.calibrate import describe

#: ``predictions.csv`` columns (see docs/model.md); ``lookup_*`` with a lookup database,
#: ``geo_*``/``fused_*`` with ``--map``. Empty cells: no value (rejected, non-finite).
PREDICTION_COLUMNS = ("row", "image", "t_s", "x_m", "y_m", "yaw_deg", "pred_x_m", "pred_y_m",
                      "pred_yaw_deg", "pos_err_m", "yaw_err_deg")
LOOKUP_COLUMNS = ("lookup_x_m", "lookup_y_m", "lookup_yaw_deg", "lookup_pos_err_m",
                  "lookup_yaw_err_deg")
MAP_COLUMNS = ("geo_accepted", "geo_reason", "geo_x_m", "geo_y_m", "geo_yaw_deg",
               "geo_pos_err_m", "geo_yaw_err_deg", "geo_inliers", "fused_source", "fused_x_m",
               "fused_y_m", "fused_yaw_deg", "fused_pos_err_m", "fused_yaw_err_deg")


@dataclass
class Evaluation:
    """Predictions and ground truth on the evaluation rows, plus the summary report.

    ``pred`` rows may be non-finite (a broken model); ``pos_err``/``yaw_err`` are then NaN and
    the report counts them. ``lookup``, ``geo`` and ``fused`` are (N, 3) poses (NaN where
    there is none) when computed; ``views``: the ``evaluation.mcap`` written, if any.
    """

    rows: np.ndarray
    t_s: np.ndarray
    truth: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pred: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pos_err: np.ndarray
    yaw_err: np.ndarray
    report: dict[str, Any]
    lookup: np.ndarray | None = None
    geo: np.ndarray | None = None
    geo_fixes: list[Any] = field(default_factory=list)
    fused: np.ndarray | None = None
    views: Path | None = None


def _clean(obj: Any) -> Any:
    """JSON-safe: non-finite floats become None (the report holds no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """``doc`` as JSON at ``path`` (atomic), non-finite numbers as null."""
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(_clean(doc), indent=1, sort_keys=True, allow_nan=False)
                           + "\n", encoding="utf-8")
    except OSError as err:
        raise UsageError(f"{path}: cannot write ({err.strerror or err})") from err


def _fmt(v: float, digits: int) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else ""


def write_predictions(ev: Evaluation, ds: Dataset, path: Path) -> None:
    """``predictions.csv``: one row per scored frame (:data:`PREDICTION_COLUMNS`, then the
    lookup's and the map's columns where computed)."""
    cols = list(PREDICTION_COLUMNS)
    if ev.lookup is not None:
        cols += LOOKUP_COLUMNS
    if ev.geo is not None:
        cols += MAP_COLUMNS

    def pose_cells(p: np.ndarray, i: int) -> list[str]:
        pe, ye = pose_errors(p[i:i + 1], ev.truth[i:i + 1])
        return [_fmt(p[i, 0], 4), _fmt(p[i, 1], 4), _fmt(p[i, 2], 3), _fmt(float(pe[0]), 4),
                _fmt(float(ye[0]), 3)]
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for i, r in enumerate(ev.rows):
                row = [int(r), ds.labels["image"][r], f"{ev.t_s[i]:.3f}",
                       *(_fmt(v, 4) for v in ev.truth[i]), *pose_cells(ev.pred, i)]
                if ev.lookup is not None:
                    row += pose_cells(ev.lookup, i)
                if ev.geo is not None and ev.fused is not None:
                    fx = ev.geo_fixes[i]
                    accepted = bool(np.isfinite(ev.geo[i]).all())
                    row += [int(accepted), "" if accepted else str(fx.reason or "non_finite"),
                            *pose_cells(ev.geo, i), int(fx.inliers),
                            "geometric" if accepted else (ev.report.get("fallback") or {}).get(
                                "source") or "", *pose_cells(ev.fused, i)]
                w.writerow(row)
    except OSError as err:
        raise UsageError(f"{path}: cannot write ({err.strerror or err})") from err


#: the plots, named in the warning when matplotlib is missing (they are skipped)
PLOTS_NEED = "evaluate's plots"


def write_plots(ev: Evaluation, out: Path) -> list[Path]:
    """trajectory.png, error_hist.png, error_time.png, error_floor.png in ``out``."""
    require_matplotlib(PLOTS_NEED)
    import matplotlib.pyplot as plt
    files = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        files.append(out / name)

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(ev.truth[:, 0], ev.truth[:, 1], ".", ms=2, label="ground truth")
    ax.plot(ev.pred[:, 0], ev.pred[:, 1], ".", ms=2, alpha=0.6, label="predicted")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    save(fig, "trajectory.png")

    ok = np.isfinite(ev.pos_err) & np.isfinite(ev.yaw_err)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.hist(ev.pos_err[ok], bins=40)
    a.set_xlabel("position error (m)")
    b.hist(ev.yaw_err[ok], bins=40, color="C1")
    b.set_xlabel("yaw error (deg)")
    save(fig, "error_hist.png")

    fig, a = plt.subplots(figsize=(9, 3.5))
    a.plot(ev.t_s, ev.pos_err, ".", ms=2)
    a.set_xlabel("time (s)")
    a.set_ylabel("position error (m)", color="C0")
    b = a.twinx()
    b.plot(ev.t_s, ev.yaw_err, ".", ms=2, color="C1")
    b.set_ylabel("yaw error (deg)", color="C1")
    save(fig, "error_time.png")

    fig, a = plt.subplots(figsize=(9, 4))
    sc = a.scatter(ev.truth[:, 0], ev.truth[:, 1], c=ev.pos_err, s=4, cmap="viridis")
    fig.colorbar(sc, ax=a, label="position error (m)")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x (m)")
    a.set_ylabel("y (m)")
    save(fig, "error_floor.png")
    return files


def format_report(rep: dict[str, Any]) -> str:
    """A few human-readable lines of a report; with a map, one table row per method."""
    def cell(v: Any, digits: int) -> str:
        return f"{v:.{digits}f}" if isinstance(v, (int, float)) else "-"

    def line(name: str, s: dict[str, Any]) -> str:
        if "position_m" not in s:
            return f"{name:<28} no frames scored"
        p, y = s["position_m"], s["yaw_deg"]
        return (f"{name:<28} pos mean {p['mean']:.3f} m  median {p['median']:.3f}  "
                f"p95 {p['p95']:.3f}  |  yaw mean {y['mean']:.2f} deg  median "
                f"{y['median']:.2f}  p95 {y['p95']:.2f}  |  <=5cm/5deg "
                f"{100 * s['within_5cm_5deg']:.0f}%  <=10cm/5deg "
                f"{100 * s['within_10cm_5deg']:.0f}%")
    out = [f"{rep['model'].get('frames', 0)} frames scored: {rep.get('scored_rows', '')}; "
           f"lookup database: {rep.get('lookup_database', '')}"]
    if rep.get("not_scored"):
        out.append("not scored: " + ", ".join(f"{k} {v}" for k, v in rep["not_scored"].items()))
    if "methods" in rep:
        out.append(f"{'method':<12} {'frames':>6} {'mean m':>8} {'median m':>9} {'p95 m':>7} "
                   f"{'mean deg':>9} {'median deg':>11} {'p95 deg':>8} {'<=5cm/5deg':>11}")
        for name, s in rep["methods"].items():
            p, y = s.get("position_m", {}), s.get("yaw_deg", {})
            share = s.get("within_5cm_5deg")
            out.append(f"{name:<12} {s.get('frames', 0):>6} {cell(p.get('mean'), 3):>8} "
                       f"{cell(p.get('median'), 3):>9} {cell(p.get('p95'), 3):>7} "
                       f"{cell(y.get('mean'), 2):>9} {cell(y.get('median'), 2):>11} "
                       f"{cell(y.get('p95'), 2):>8} "
                       f"{(cell(100 * share, 0) + '%') if share is not None else '-':>11}")
        m = rep["map"]
        rej = ", ".join(f"{k} {v}" for k, v in m["rejected"].items()) or "none"
        out.append(f"geometric: {m['accepted']} of {m['frames']} accepted; rejected: {rej} "
                   "(geometric errors are of accepted fixes, its shares of all frames)")
        fb = rep.get("fallback") or {}
        sel = ", ".join(f"{k} {v:.3f} m" for k, v in (fb.get("select_mean_m") or {}).items()
                        if v is not None) or "none measured"
        fe = (fb.get("errors") or {}).get("position_m") or {}
        out.append(f"fused = the fix, else the fallback {fb.get('source') or 'none'} (asked "
                   f"{fb.get('asked')}; select-row mean: {sel})"
                   + (f"; the fallback's own error on its {fb['frames']} frames: mean "
                      f"{fe['mean']:.3f} m" if fb.get("frames") and fe else ""))
        out.extend(describe(m.get("calibration") or {}))
    else:
        prec = rep.get("model_precision", "fp32")
        out.append(line(f"model ({rep['architecture']}{'' if prec == 'fp32' else ' ' + prec})",
                        rep["model"]))
        for k, v in rep["baselines"].items():
            out.append(line(k, v))
    if "model_vs_lookup_position" in rep:
        r = rep["model_vs_lookup_position"]
        out.append(f"model position error is {r:.2f}x better than the thumbnail lookup"
                   if r >= 1 else f"model is WORSE than the thumbnail lookup ({1 / r:.2f}x)")
    return "\n".join(out)
