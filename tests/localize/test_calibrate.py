"""Gates learnt from select rows: the margin rule, its fall-backs, the verification pass."""

from __future__ import annotations

import math

import numpy as np
import pytest

from youbotloc.config.localize import CalibrationConfig, Gates
from youbotloc.localize import calibrate as cal
from youbotloc.localize.api import GeometricFix, PlaceCheck
from youbotloc.types import Pose2D

CFG = CalibrationConfig(margin=0.5, min_inliers_floor=15, min_select_rows=3, min_wrong=3)


def cand(inliers: int, matches: int, right: bool, chosen: bool = False, reproj: float = 1.0,
         cells: float = 0.5) -> cal.Candidate:
    return cal.Candidate(0, inliers, matches, reproj, cells, 0.01 if right else 2.0,
                         0.1 if right else 30.0, right, chosen, wrong=not right)


def frame(chosen: cal.Candidate, *others: cal.Candidate, nees: float = float("nan")
          ) -> cal.FrameProbe:
    return cal.FrameProbe(0, (chosen, *others), chosen, nees, (0.0, 0.0, 0.0))


def test_the_share_gate_that_keeps_most_rows_wins_and_the_inlier_gate_clears_the_wrong() -> None:
    # wrong places: many matches, few of them inliers (share 0.1 and below)
    wrong = [cand(30, 300, False), cand(20, 200, False), cand(12, 300, False)]
    frames = [frame(cand(25, 50, True, True, reproj=1.0, cells=0.30), wrong[0]),
              frame(cand(40, 80, True, True, reproj=1.2, cells=0.45), wrong[1]),
              frame(cand(100, 150, True, True, reproj=0.8, cells=0.60), wrong[2]),
              frame(cand(35, 350, True, True))]   # right, but share 0.1 like the wrong ones
    c = cal.choose_gates(frames, CFG, 2.0)
    assert c.gates is not None and c.reason is None
    # at share 0.175 or more every wrong candidate (share <= 0.1, x1.5 = 0.15) is refused by
    # the share gate, so the inlier gate falls to its floor and 3 rows pass; below it, the
    # inlier gate is floor(30 x 1.5) + 1 = 46 and 1 row passes. Of the pairs that pass 3, the
    # loosest: share 0.175 and no coverage gate
    assert c.gates.min_inlier_share == pytest.approx(0.175)
    assert c.gates.min_inliers == 15 and c.accepted == 3
    assert c.gates.max_reproj_px == pytest.approx(1.2 * 1.5)
    assert c.gates.min_inlier_cells == 0.0
    assert c.gates.min_matches == 15 and c.gates.early_exit_inliers == 15
    assert c.gates.local_map_below == 30 and c.gates.ransac_px == 2.0
    assert (c.wrong_candidates, c.right_candidates) == (3, 4)
    assert c.max_wrong_inliers == 30


def test_a_wrong_place_with_a_high_share_pushes_the_inlier_gate_up() -> None:
    wrong = [cand(30, 60, False), cand(10, 100, False), cand(8, 80, False)]  # share 0.5
    frames = [frame(cand(50, 100, True, True), *wrong), frame(cand(40, 400, True, True)),
              frame(cand(100, 150, True, True)), frame(cand(45, 90, True, True))]
    c = cal.choose_gates(frames, CFG, 4.0)
    assert c.gates is not None
    # 0.5 x 1.5 = 0.75 is above every share gate tried: the 30-inlier wrong place is never
    # refused by share, so the inlier gate is floor(30 x 1.5) + 1 = 46
    assert c.gates.min_inliers == 46
    assert c.accepted == 2  # 50 and 100 inliers; 40 and 45 fall under it


def test_every_wrong_candidate_fails_a_gate_by_the_margin() -> None:
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(40):
        right = cand(int(rng.integers(20, 300)), int(rng.integers(300, 600)), True, True,
                     reproj=float(rng.uniform(0.5, 2.0)), cells=float(rng.uniform(0.2, 0.9)))
        wrongs = [cand(int(rng.integers(6, 40)), int(rng.integers(40, 400)), False)
                  for _ in range(3)]
        frames.append(frame(right, *wrongs))
    c = cal.choose_gates(frames, CFG, 2.0)
    g = c.gates
    assert g is not None
    for f in frames:
        for w in f.candidates:
            if not w.right:
                assert (w.inliers * 1.5 < g.min_inliers
                        or w.share * 1.5 < g.min_inlier_share
                        or w.cells * 1.5 < g.min_inlier_cells)
    kept = [f.chosen for f in frames if f.chosen is not None
            and f.chosen.inliers >= g.min_inliers and f.chosen.share >= g.min_inlier_share
            and f.chosen.cells >= g.min_inlier_cells]
    assert len(kept) == c.accepted > 0
    assert all(k.reproj_px <= g.max_reproj_px and k.cells >= g.min_inlier_cells for k in kept)


def test_matches_bunched_in_few_cells_are_refused_by_coverage_not_by_inliers() -> None:
    # the wrong places have many inliers and a high share, but cover 2 of the 40 cells
    wrong = [cand(60, 80, False, cells=0.05), cand(50, 70, False, cells=0.05),
             cand(45, 60, False, cells=0.05)]
    frames = [frame(cand(30, 60, True, True, cells=0.3), wrong[0]),
              frame(cand(40, 60, True, True, cells=0.25), wrong[1]),
              frame(cand(35, 60, True, True, cells=0.2), wrong[2])]
    c = cal.choose_gates(frames, CFG, 2.0)
    assert c.gates is not None and c.accepted == 3
    # coverage 0.05 x 1.5 = 0.075 is under every coverage gate from 0.1 up: the inlier gate
    # drops to its floor; the loosest such gate is 0.1 (and no share gate)
    assert c.gates.min_inliers == 15 and c.gates.min_inlier_cells == pytest.approx(0.1)
    assert c.gates.min_inlier_share == 0.0


def test_a_poor_solution_of_the_right_place_is_counted_not_margined() -> None:
    """0.1 to 0.3 m off: neither right nor wrong. It does not push the gates up (it looks
    like a right one), and a row whose best is poor may be accepted."""
    t = cal.Truth(Pose2D(0.0, 0.0, 0.0))
    fixes = [GeometricFix(False, "too_few_inliers", places=(
        PlaceCheck(0, 100, 50, 1.0, 0.5, Pose2D(0.2, 0.0, 0.0)),      # poor: 0.2 m off
        PlaceCheck(1, 100, 20, 1.0, 0.5, Pose2D(3.0, 0.0, 0.0))),     # wrong: 3 m off
        chosen=0)] * 4
    frames = cal.probe(fixes, [0, 1, 2, 3], [t] * 4, CFG, np.zeros((2, 3)))
    c = cal.choose_gates(frames, CFG, 2.0)
    assert (c.right_candidates, c.poor_candidates, c.wrong_candidates) == (0, 4, 4)
    assert c.gates is not None and c.gates.min_inliers == 31 and c.accepted == 4


def test_too_few_rows_or_wrong_candidates_keep_the_conservative_gates() -> None:
    frames = [frame(cand(50, 100, True, True), cand(10, 100, False)) for _ in range(2)]
    frames += [frame(cand(50, 100, True, True)) for _ in range(3)]
    c = cal.choose_gates(frames, CFG, 2.0)
    assert c.gates is None and c.wrong_candidates == 2 and "min_wrong 3" in str(c.reason)
    c = cal.choose_gates(frames[:2], CFG, 2.0)
    assert c.gates is None and "min_select_rows 3" in str(c.reason)


def test_cov_scale_makes_the_errors_consistent() -> None:
    frames = [frame(cand(50, 100, True, True), nees=4 * cal.CHI2_3_MEDIAN) for _ in range(12)]
    assert cal.cov_scale(frames, 6.0) == pytest.approx(4.0)
    assert cal.cov_scale(frames[:5], 6.0) == 6.0  # too few fixes: the default


def _fix(places: list[tuple[int, int, int, Pose2D]], accepted_pose: Pose2D | None,
         inliers: int = 0) -> GeometricFix:
    checks = tuple(PlaceCheck(k, m, i, 1.0, 0.5, p) for k, i, m, p in places)
    return GeometricFix(accepted_pose is not None, None if accepted_pose else "too_few_inliers",
                        accepted_pose, inliers=inliers, places=checks, chosen=0,
                        raw_cov=np.eye(3) * 1e-4)


def test_calibrate_verifies_and_raises_the_gate_over_a_wrong_fix() -> None:
    truth = [cal.Truth(Pose2D(float(i), 0.0, 0.0)) for i in range(6)]
    kf_label = np.array([[float(i), 0.0, 0.0] for i in range(6)])
    far = Pose2D(50.0, 0.0, 0.0)

    def run(gates: Gates, probe: bool) -> list[GeometricFix]:
        out = []
        for i, t in enumerate(truth):
            places = [(i, 80, 100, t.pose), (5, 10, 200, far), (5, 8, 100, far),
                      (5, 7, 90, far)]
            if probe:
                out.append(_fix(places, None))
            elif i == 0 and gates.min_inliers <= 60:
                # the live localizer accepts a wrong place with 60 inliers the probe missed
                out.append(_fix(places, far, inliers=60))
            else:
                out.append(_fix(places, t.pose if gates.min_inliers <= 80 else None,
                                inliers=80))
        return out

    rec = cal.calibrate(run, list(range(6)), truth, CFG, kf_label, keyframes=6)
    assert rec["status"] == "calibrated"
    # probe: wrong max 10 -> 16; the verification sees a wrong fix of 60 inliers -> 91
    assert rec["gates"]["min_inliers"] == math.floor(60 * 1.5) + 1
    assert rec["select"]["wrong"] == 0
    assert rec["candidates"] == {"right": 6, "poor": 0, "wrong": 18, "max_wrong_inliers": 10,
                                 "max_wrong_share": 0.08}
    assert rec["fallback"]["retrieval"]["rows"] == 6
    assert rec["fallback"]["retrieval"]["mean_m"] == pytest.approx(0.0)
    lines = cal.describe(rec)
    assert "gates calibrated on 6 select rows" in lines[0] and "margin 50 %" in lines[0]


def test_candidate_error_uses_the_6dof_pose_where_known() -> None:
    t = np.eye(4)
    tilted = np.eye(4)
    a = math.radians(12.0)
    tilted[:3, :3] = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)],
                               [0, math.sin(a), math.cos(a)]])
    p = Pose2D(0.0, 0.0, 0.0)
    m, d = cal.candidate_error(p, tilted, cal.Truth(p, t))
    assert m == pytest.approx(0.0) and d == pytest.approx(12.0)
    m, d = cal.candidate_error(Pose2D(0.3, 0.4, 0.0), None, cal.Truth(p))
    assert m == pytest.approx(0.5) and d == pytest.approx(0.0)
