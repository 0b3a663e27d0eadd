"""youbotloc.evaluate.metrics: summaries (hand-worked) and the thumbnail lookup."""

from __future__ import annotations

import numpy as np
import pytest

from youbotloc.evaluate.metrics import lookup_baseline, summarise, thumbnails
from youbotloc.geometry import position_error_m


def test_position_error_and_summary() -> None:
    pe = position_error_m(np.array([[3.0, 4.0], [0.0, 0.0]]), np.zeros((2, 2)))
    np.testing.assert_allclose(pe, [5.0, 0.0])
    s = summarise(np.array([0.01, 0.04, 0.08, 0.5]), np.array([1.0, 3.0, 4.0, 1.0]))
    assert s["frames"] == 4
    assert s["position_m"]["mean"] == pytest.approx(0.1575)
    assert s["position_m"]["median"] == pytest.approx(0.06)
    assert s["within_5cm_2deg"] == pytest.approx(0.25)
    assert s["within_10cm_5deg"] == pytest.approx(0.75)
    assert s["yaw_deg"]["p50"] == pytest.approx(2.0)
    assert summarise(np.zeros(0), np.zeros(0)) == {"frames": 0}


def test_lookup_baseline_finds_the_identical_frame() -> None:
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 255, size=(20, 24, 32, 3), dtype=np.uint8)
    poses = np.stack([np.arange(20.0), -np.arange(20.0), np.arange(20.0) * 5], axis=1)
    db = thumbnails(imgs)
    q = thumbnails(imgs[[3, 17]])
    np.testing.assert_allclose(lookup_baseline(db, poses, q), poses[[3, 17]])
    # brightness changes do not move the lookup (zero-mean, unit-norm thumbnails)
    brighter = np.clip(imgs[[5]].astype(int) // 2 + 40, 0, 255).astype(np.uint8)
    np.testing.assert_allclose(lookup_baseline(db, poses, thumbnails(brighter)), poses[[5]])


def test_summary_p95_five_cm_five_deg_and_non_finite_rows() -> None:
    pos = np.array([0.01, 0.04, 0.08, 0.5, np.nan])
    yaw = np.array([1.0, 3.0, 4.0, 1.0, 2.0])
    s = summarise(pos, yaw)
    # hand-worked: linear interpolation at 0.95 * 3 = 2.85 between 0.08 and 0.5
    assert s["position_m"]["p95"] == pytest.approx(0.08 + 0.85 * 0.42)
    assert s["within_5cm_5deg"] == pytest.approx(0.5)  # rows 0 and 1 of the 4 finite ones
    assert s["frames"] == 4 and s["non_finite"] == 1
    assert summarise(np.array([np.inf]), np.array([1.0])) == {"frames": 0, "non_finite": 1}
