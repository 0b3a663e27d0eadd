"""Acceptance gates learnt from the dataset's own held-out rows.

``map build`` makes a first map from the split's train rows and localizes every select row
against it with no prior and the gates open (:func:`probe`): each candidate place keeps the
numbers the gates use (inliers, inlier share, reprojection error, grid coverage) and whether
its pose is right, checked against the row's label (6-DoF where the dataset has the camera
pose). :func:`choose_gates` then sets

* the inlier, inlier-share and grid-coverage gates ``margin`` above every wrong candidate
  seen: a wrong candidate is refused by at least one of them even after multiplying its
  inliers, its share and its coverage by ``1 + margin``; of the (share, coverage) pairs on a
  grid, with the inlier gate that each leaves, the one that accepts the most select rows
  wins (on a tie, the loosest: the most room for rows the select set did not show);
* the reprojection gate ``margin`` outside the right places it accepts, so that it refuses
  none of those;
* ``min_matches`` to the inlier gate where that is below the conservative one (a place with
  fewer matches may still reach the gate through the local map), ``early_exit_inliers`` to
  the inlier gate (past ``min_places``, a place that would be accepted ends the search),
  ``local_map_below`` to twice it, and ``cov_scale`` so that the accepted
  fixes' errors are consistent with their covariance (median NEES of a chi-square with 3
  degrees of freedom).

With too few select rows, or fewer than ``min_wrong`` wrong candidates (nothing to set a
margin over), the map keeps the conservative :class:`~youbotloc.config.localize.Gates` and
says why. The chosen gates are then run on the select rows as the live localizer runs them
(:func:`verify`), and raised over any wrong fix that shows up. The curve of accepted rows
and wrong fixes against the inlier gate, the counts and the margin go into the map header.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from youbotloc.config.localize import CalibrationConfig, Gates, LocalizerConfig
from youbotloc.config.parse import to_plain
from youbotloc.geometry import wrap_angle
from youbotloc.localize.api import GeometricFix
from youbotloc.types import Pose2D

log = logging.getLogger(__name__)

#: the median of a chi-square with 3 degrees of freedom
CHI2_3_MEDIAN = 2.366
#: share and grid-coverage gates tried (the inlier gate follows from each pair)
SHARE_GRID = tuple(round(0.025 * i, 3) for i in range(21))  # 0 .. 0.5
CELLS_GRID = tuple(round(0.025 * i, 3) for i in range(17))  # 0 .. 0.4


@dataclass(frozen=True)
class Truth:
    """A select row's true pose: the planar label and, where known, the 6-DoF camera."""

    pose: Pose2D
    t_map_cam: np.ndarray | None = None


@dataclass(frozen=True)
class Candidate:
    """One verified place of one select row, as the gates see it."""

    row: int
    inliers: int
    matches: int
    reproj_px: float
    cells: float
    err_m: float
    err_deg: float
    right: bool
    chosen: bool
    wrong: bool = False  # beyond wrong_m / wrong_deg; neither right nor wrong: poor

    @property
    def poor(self) -> bool:
        """The right place, solved too far off to be right (between the two thresholds)."""
        return not self.right and not self.wrong

    @property
    def share(self) -> float:
        return self.inliers / self.matches if self.matches else 0.0


@dataclass(frozen=True)
class FrameProbe:
    """A select row localized with the gates open."""

    row: int
    candidates: tuple[Candidate, ...]
    chosen: Candidate | None
    nees: float  # of the chosen solution against the truth (unscaled covariance); NaN if none
    retrieval_err: tuple[float, float, float] | None  # dx, dy, dyaw of the fallback pose


def candidate_error(pose: Pose2D | None, t_map_cam: np.ndarray | None, truth: Truth
                    ) -> tuple[float, float]:
    """(metres, degrees) between a candidate's solution and the truth: the 6-DoF camera poses
    where both are known, else the planar poses."""
    if t_map_cam is not None and truth.t_map_cam is not None:
        a, b = np.asarray(t_map_cam), np.asarray(truth.t_map_cam)
        d = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
        c = (float(np.trace(a[:3, :3].T @ b[:3, :3])) - 1.0) / 2.0
        return d, math.degrees(math.acos(max(-1.0, min(1.0, c))))
    if pose is None:
        return float("inf"), float("inf")
    return (math.hypot(pose.x - truth.pose.x, pose.y - truth.pose.y),
            math.degrees(abs(wrap_angle(pose.yaw - truth.pose.yaw))))


def probe_gates(ransac_px: float) -> Gates:
    """Gates that refuse nothing the solver returns (the probe records, it does not judge)."""
    return Gates(ransac_px=ransac_px, min_matches=6, min_inliers=6, min_inlier_share=0.0,
                 max_reproj_px=50.0, min_inlier_cells=0.0, early_exit_inliers=100_000,
                 local_map_below=100_000, cov_scale=1.0)


def probe_config(cfg: LocalizerConfig) -> LocalizerConfig:
    """``cfg`` verifying every place it retrieves and solving each (no early exit, no bound
    from the best so far): every wrong candidate is seen."""
    return replace(cfg, min_places=cfg.places, ambiguity_ratio=0.0)


def probe(fixes: Sequence[GeometricFix], rows: Sequence[int], truths: Sequence[Truth],
          cal: CalibrationConfig, kf_label: np.ndarray) -> list[FrameProbe]:
    """What the probe localizer's answers (one per select row) say about every candidate."""
    out: list[FrameProbe] = []
    for fix, row, truth in zip(fixes, rows, truths):
        cands: list[Candidate] = []
        chosen: Candidate | None = None
        for n, pc in enumerate(fix.places):
            if pc.inliers < 6 or pc.pose is None:
                continue
            em, ed = candidate_error(pc.pose, pc.t_map_cam, truth)
            c = Candidate(int(row), pc.inliers, pc.matches, float(pc.reproj_px),
                          float(pc.cells), em, ed,
                          em <= cal.right_m and ed <= cal.right_deg, n == fix.chosen,
                          em > cal.wrong_m or ed > cal.wrong_deg)
            cands.append(c)
            if c.chosen:
                chosen = c
        nees = float("nan")
        if chosen is not None and fix.raw_cov is not None:
            p = fix.places[fix.chosen].pose
            assert p is not None
            e = np.array([p.x - truth.pose.x, p.y - truth.pose.y,
                          wrap_angle(p.yaw - truth.pose.yaw)])
            try:
                nees = float(e @ np.linalg.solve(np.asarray(fix.raw_cov), e))
            except np.linalg.LinAlgError:
                nees = float("nan")
        rerr = None
        if fix.places:
            best = max(fix.places, key=lambda p: (p.inliers, p.matches))
            lab = kf_label[best.keyframe]
            rerr = (float(lab[0] - truth.pose.x), float(lab[1] - truth.pose.y),
                    float(wrap_angle(float(lab[2]) - truth.pose.yaw)))
        out.append(FrameProbe(int(row), tuple(cands), chosen, nees, rerr))
    return out


@dataclass(frozen=True)
class GateChoice:
    """What :func:`choose_gates` decided."""

    gates: Gates | None       # None: the conservative gates (``reason`` says why)
    reason: str | None
    accepted: int             # select rows the gates accept (predicted from the probe)
    rows: int
    right_candidates: int
    poor_candidates: int
    wrong_candidates: int
    max_wrong_inliers: int
    max_wrong_share: float
    curve: list[list[int]]  # [inlier gate, rows accepted, wrong rows accepted, wrong cands]


def choose_gates(frames: Sequence[FrameProbe], cal: CalibrationConfig, ransac_px: float,
                 base: Gates | None = None) -> GateChoice:
    """The gates for one RANSAC threshold (see the module docstring)."""
    base = base or Gates()
    m = cal.margin
    cands = [c for f in frames for c in f.candidates]
    wrong = [c for c in cands if c.wrong]
    # rows the gates should accept: their chosen solution is right, or poor (the right place
    # solved 0.1 to 0.3 m off: not separable from the right ones by what the gates see, and
    # no worse than a fallback)
    right_rows = [f.chosen for f in frames if f.chosen is not None and not f.chosen.wrong]
    n = len(frames)
    common: dict[str, Any] = {"rows": n, "right_candidates": sum(1 for c in cands if c.right),
              "poor_candidates": sum(1 for c in cands if c.poor),
              "wrong_candidates": len(wrong),
              "max_wrong_inliers": max((c.inliers for c in wrong), default=0),
              "max_wrong_share": max((c.share for c in wrong), default=0.0)}
    if n < cal.min_select_rows:
        return GateChoice(None, f"{n} select rows, fewer than "
                                f"map.calibration.min_select_rows {cal.min_select_rows}",
                          0, curve=[], **common)
    if len(wrong) < cal.min_wrong:
        return GateChoice(None, f"{len(wrong)} wrong candidates seen on {n} select rows, "
                                f"fewer than map.calibration.min_wrong {cal.min_wrong}: "
                                "no margin to set", 0, curve=[], **common)
    w_inl = np.array([c.inliers for c in wrong], np.float64)
    w_share = np.array([c.share for c in wrong], np.float64)
    w_cells = np.array([c.cells for c in wrong], np.float64)
    p_inl = np.array([c.inliers for c in right_rows], np.float64)
    p_share = np.array([c.share for c in right_rows], np.float64)
    p_cells = np.array([c.cells for c in right_rows], np.float64)
    best: tuple[int, float, float, int] | None = None  # (accepted, share, cells, inliers)
    for s_gate in SHARE_GRID:
        for c_gate in CELLS_GRID:
            # the wrong candidates neither the share nor the coverage gate refuses with the
            # margin: the inlier gate must
            alive = (w_share * (1 + m) >= s_gate) & (w_cells * (1 + m) >= c_gate)
            top = float(w_inl[alive].max()) if alive.any() else 0.0
            i_gate = max(cal.min_inliers_floor, int(math.floor(top * (1 + m))) + 1)
            acc = int(np.sum((p_inl >= i_gate) & (p_share >= s_gate) & (p_cells >= c_gate)))
            # equal acceptance: the looser share and coverage gates (found first), which leave
            # the right rows the most room on rows the select set did not show
            if best is None or acc > best[0]:
                best = (acc, s_gate, c_gate, i_gate)
    assert best is not None
    acc, s_gate, c_gate, i_gate = best
    ok = (p_inl >= i_gate) & (p_share >= s_gate) & (p_cells >= c_gate)
    kept = [c for c, k in zip(right_rows, ok) if k]
    reproj = max((c.reproj_px for c in kept), default=ransac_px)
    gates = Gates(ransac_px=ransac_px, min_matches=min(base.min_matches, i_gate),
                  min_inliers=i_gate,
                  min_inlier_share=s_gate,
                  max_reproj_px=min(50.0, max(1e-3, reproj * (1 + m))),
                  min_inlier_cells=c_gate, early_exit_inliers=i_gate,
                  local_map_below=2 * i_gate, cov_scale=cov_scale(frames, base.cov_scale))
    return GateChoice(gates, None, acc, curve=_curve(frames, s_gate, c_gate, cal), **common)


def _curve(frames: Sequence[FrameProbe], s_gate: float, c_gate: float,
           cal: CalibrationConfig) -> list[list[int]]:
    """Rows accepted, wrong rows accepted and wrong candidates passing against the inlier
    gate, at the chosen share and coverage gates (about 24 points from 6 up)."""
    chosen = [f.chosen for f in frames if f.chosen is not None]
    wrong = [c for f in frames for c in f.candidates if c.wrong]
    hi = max((c.inliers for c in chosen), default=cal.min_inliers_floor)
    gates = sorted({int(round(g)) for g in np.geomspace(6, max(7, hi), 24)})
    out = []
    for g in gates:
        def passes(c: Candidate, g: int = g) -> bool:
            return c.inliers >= g and c.share >= s_gate and c.cells >= c_gate
        acc = [c for c in chosen if passes(c)]
        out.append([g, len(acc), sum(1 for c in acc if c.wrong),
                    sum(1 for c in wrong if passes(c))])
    return out


def cov_scale(frames: Sequence[FrameProbe], default: float) -> float:
    """The factor that makes the fixes' errors (right and poor: what the gates accept)
    consistent with their covariance: median NEES over the chi-square(3) median (the
    conservative default with fewer than 10 fixes)."""
    nees = np.array([f.nees for f in frames if f.chosen is not None and not f.chosen.wrong
                     and math.isfinite(f.nees)], np.float64)
    if nees.size < 10:
        return default
    return float(np.clip(np.median(nees) / CHI2_3_MEDIAN, 1.0, 1e4))


def fallback_stats(frames: Sequence[FrameProbe]) -> dict[str, Any]:
    """The retrieval fallback's errors on the select rows (where a place was verified):
    mean / median position (m) and yaw (deg), and the error covariance (bias included)."""
    e = np.array([f.retrieval_err for f in frames if f.retrieval_err is not None], np.float64)
    if e.size == 0:
        return {"rows": 0}
    pos = np.hypot(e[:, 0], e[:, 1])
    yaw = np.degrees(np.abs(e[:, 2]))
    cov = (e.T @ e) / len(e)
    return {"rows": int(len(e)), "mean_m": float(pos.mean()), "median_m": float(np.median(pos)),
            "mean_deg": float(yaw.mean()), "median_deg": float(np.median(yaw)),
            "cov": cov.tolist()}


def verify(fixes: Sequence[GeometricFix], truths: Sequence[Truth], cal: CalibrationConfig
           ) -> dict[str, Any]:
    """Select-row counts of the final gates: accepted, wrong fixes (beyond ``wrong_m`` /
    ``wrong_deg``), the largest wrong fix's inliers, and rejections by reason."""
    acc = wrong = 0
    worst = 0
    reasons: Counter[str] = Counter()
    errs = []
    for fix, truth in zip(fixes, truths):
        if not fix.accepted:
            reasons[str(fix.reason)] += 1
            continue
        acc += 1
        em, ed = candidate_error(fix.pose, fix.t_map_cam, truth)
        errs.append(em)
        if em > cal.wrong_m or ed > cal.wrong_deg:
            wrong += 1
            worst = max(worst, fix.inliers)
    n = len(fixes)
    return {"rows": n, "accepted": acc, "rate": acc / n if n else 0.0, "wrong": wrong,
            "worst_wrong_inliers": worst, "rejected": dict(sorted(reasons.items())),
            "mean_m": float(np.mean(errs)) if errs else None}


def calibrate(run: Callable[[Gates, bool], list[GeometricFix]], rows: Sequence[int],
              truths: Sequence[Truth], cal: CalibrationConfig, kf_label: np.ndarray,
              keyframes: int) -> dict[str, Any]:
    """The calibration record of a map (its header's ``calibration``).

    Args:
        run: localizes every select row against the first map with the given gates;
            ``probe=True`` also verifies every place (:func:`probe_config`).
        rows, truths: the select rows and their true poses.
        cal: the calibration settings.
        kf_label: the first map's keyframe label poses (the retrieval fallback's poses).
        keyframes: how many keyframes the first map has.
    """
    rec: dict[str, Any] = {"method": "margin over the wrong candidates (docs/localize.md)",
                           "select_rows": len(rows), "first_map_keyframes": keyframes,
                           "margin": cal.margin, "settings": to_plain(cal)}
    if len(rows) < cal.min_select_rows:
        rec.update(status="conservative",
                   reason=f"{len(rows)} select rows, fewer than "
                          f"map.calibration.min_select_rows {cal.min_select_rows}")
        return rec
    choices: list[tuple[GateChoice, list[FrameProbe]]] = []
    for px in cal.ransac_px:
        frames = probe(run(probe_gates(px), True), rows, truths, cal, kf_label)
        choices.append((choose_gates(frames, cal, px), frames))
        c = choices[-1][0]
        log.info("calibration at ransac %.1f px: %s", px,
                 f"{c.accepted} of {c.rows} select rows accepted" if c.gates else c.reason)
    choice, frames = max(choices, key=lambda cf: (cf[0].gates is not None, cf[0].accepted,
                                                  -cf[0].gates.ransac_px if cf[0].gates
                                                  else 0.0))
    rec["tried"] = [{"ransac_px": c.gates.ransac_px if c.gates else px,
                     "accepted": c.accepted, "reason": c.reason}
                    for (c, _f), px in zip(choices, cal.ransac_px)]
    rec["candidates"] = {"right": choice.right_candidates, "poor": choice.poor_candidates,
                         "wrong": choice.wrong_candidates,
                         "max_wrong_inliers": choice.max_wrong_inliers,
                         "max_wrong_share": round(choice.max_wrong_share, 4)}
    rec["fallback"] = {"retrieval": fallback_stats(frames)}
    if choice.gates is None:
        rec.update(status="conservative", reason=choice.reason)
        rec["select"] = verify(run(Gates(), False), truths, cal)
        return rec
    gates = choice.gates
    for _ in range(3):  # the live localizer's own answers, raised over any wrong fix
        check = verify(run(gates, False), truths, cal)
        if not check["wrong"]:
            break
        g = max(gates.min_inliers, int(math.floor(check["worst_wrong_inliers"]
                                                  * (1 + cal.margin))) + 1)
        log.warning("calibration: %d wrong fixes on the select rows with %d inliers at "
                    "most; the inlier gate goes from %d to %d", check["wrong"],
                    check["worst_wrong_inliers"], gates.min_inliers, g)
        gates = replace(gates, min_inliers=g, early_exit_inliers=g,
                        local_map_below=2 * g)
    rec.update(status="calibrated", reason=None, gates=to_plain(gates),
               predicted_accepted=choice.accepted, curve=choice.curve, select=check)
    return rec


def describe(cal: dict[str, Any]) -> list[str]:
    """A few lines on a map's calibration for ``map info``, ``map localize`` and
    ``evaluate``."""
    if not cal:
        return ["gates: conservative (the map has no calibration: built before it existed)"]
    lines = []
    sel = cal.get("select") or {}
    cands = cal.get("candidates") or {}
    if cal.get("status") == "calibrated":
        g = cal["gates"]
        lines.append(f"gates calibrated on {cal['select_rows']} select rows (margin "
                     f"{100 * cal['margin']:.0f} % over {cands.get('wrong', 0)} wrong "
                     f"candidates, max {cands.get('max_wrong_inliers', 0)} inliers / share "
                     f"{cands.get('max_wrong_share', 0):.2f}; {cands.get('right', 0)} right, "
                     f"{cands.get('poor', 0)} poor):")
        lines.append(f"  min_inliers {g['min_inliers']}, min_inlier_share "
                     f"{g['min_inlier_share']:.3f}, max_reproj_px {g['max_reproj_px']:.2f}, "
                     f"min_inlier_cells {g['min_inlier_cells']:.3f}, ransac_px "
                     f"{g['ransac_px']:g}, cov_scale {g['cov_scale']:.2f}")
    else:
        lines.append(f"gates: conservative ({cal.get('reason')})")
    if sel:
        lines.append(f"  select rows with these gates: {sel['accepted']} of {sel['rows']} "
                     f"accepted ({100 * sel['rate']:.1f} %), {sel['wrong']} wrong; rejected "
                     + (", ".join(f"{k} {v}" for k, v in sel.get("rejected", {}).items())
                        or "none"))
    curve = cal.get("curve") or []
    if curve:
        pts = curve[:: max(1, len(curve) // 8)]
        lines.append("  curve (inlier gate: rows accepted / wrong rows / wrong candidates): "
                     + ", ".join(f"{int(g)}: {int(a)}/{int(w)}/{int(wc)}"
                                 for g, a, w, wc in pts))
    fb = (cal.get("fallback") or {}).get("retrieval") or {}
    if fb.get("rows"):
        lines.append(f"  retrieval fallback on the select rows: mean {fb['mean_m']:.3f} m / "
                     f"{fb['mean_deg']:.1f} deg, median {fb['median_m']:.3f} m")
    return lines
