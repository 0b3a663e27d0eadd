"""Label interpolation against hand-worked cases, including yaw wrap-around at +-180 deg."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.dataset.interpolate import (
    AFTER,
    BEFORE,
    GAP,
    OK,
    interpolate_poses,
    label_gaps,
)
from youbotloc.geometry import wrap_rad

S = 1_000_000_000


def _one(tq: int, t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, yaw: npt.ArrayLike,
         gap: int = S) -> tuple[float, float, float, int]:
    ox, oy, oyaw, r = interpolate_poses(np.array([tq]), np.array(t), np.array(x), np.array(y),
                                        np.array(yaw), max_gap_ns=gap)
    return ox[0], oy[0], oyaw[0], r[0]


def test_linear_position_midpoint() -> None:
    # 0 s at (0, 0), 1 s at (2, -4): a quarter of the way is (0.5, -1)
    x, y, _, r = _one(S // 4, [0, S], [0.0, 2.0], [0.0, -4.0], [0.0, 0.0])
    assert r == OK and (x, y) == pytest.approx((0.5, -1.0))


def test_yaw_shortest_arc_across_180() -> None:
    # +170 deg -> -170 deg is +20 deg through 180, not -340 deg through 0
    _, _, yaw, _ = _one(S // 2, [0, S], [0, 0], [0, 0], [math.radians(170), math.radians(-170)])
    assert math.degrees(yaw) == pytest.approx(180.0)
    _, _, yaw, _ = _one(S // 4, [0, S], [0, 0], [0, 0], [math.radians(170), math.radians(-170)])
    assert math.degrees(yaw) == pytest.approx(175.0)
    _, _, yaw, _ = _one(3 * S // 4, [0, S], [0, 0], [0, 0],
                        [math.radians(170), math.radians(-170)])
    assert math.degrees(yaw) == pytest.approx(-175.0)
    # and the other way round
    _, _, yaw, _ = _one(S // 4, [0, S], [0, 0], [0, 0], [math.radians(-170), math.radians(170)])
    assert math.degrees(yaw) == pytest.approx(-175.0)


def test_yaw_small_step_near_zero() -> None:
    _, _, yaw, _ = _one(S // 2, [0, S], [0, 0], [0, 0], [math.radians(-10), math.radians(30)])
    assert math.degrees(yaw) == pytest.approx(10.0)


def test_exact_sample_and_ends() -> None:
    t = [0, S, 2 * S]
    x = [0.0, 1.0, 5.0]
    assert _one(S, t, x, x, [0, 0, 0])[0] == 1.0
    assert _one(0, t, x, x, [0, 0, 0])[3] == OK
    assert _one(2 * S, t, x, x, [0, 0, 0])[0] == 5.0
    assert _one(-1, t, x, x, [0, 0, 0])[3] == BEFORE
    assert _one(2 * S + 1, t, x, x, [0, 0, 0])[3] == AFTER
    assert math.isnan(_one(-1, t, x, x, [0, 0, 0])[0])


def test_gap_rejects_only_between_far_samples() -> None:
    t = [0, 10_000_000, 510_000_000, 520_000_000]
    v = [0.0, 1.0, 2.0, 3.0]
    assert _one(5_000_000, t, v, v, v, gap=100_000_000)[3] == OK
    assert _one(200_000_000, t, v, v, v, gap=100_000_000)[3] == GAP
    assert _one(515_000_000, t, v, v, v, gap=100_000_000)[3] == OK
    assert _one(510_000_000, t, v, v, v, gap=100_000_000)[3] == OK  # exact sample
    assert label_gaps(np.array(t), 100_000_000) == (1, 0.5)


def test_empty_labels() -> None:
    *_, r = interpolate_poses(np.array([1, 2]), np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                              np.zeros(0), max_gap_ns=S)
    assert list(r) == [BEFORE, BEFORE]


def test_unsorted_labels_refused() -> None:
    with pytest.raises(ValueError):
        interpolate_poses(np.array([1]), np.array([2, 1]), np.zeros(2), np.zeros(2),
                          np.zeros(2), max_gap_ns=S)


def test_wrap_rad_range() -> None:
    a = wrap_rad(np.array([math.pi, -math.pi, 3 * math.pi, 0.0, -3 * math.pi / 2]))
    np.testing.assert_allclose(a, [math.pi, math.pi, math.pi, 0.0, math.pi / 2])


angles = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(a=angles, b=angles, frac=st.floats(0.0, 1.0))
def test_yaw_stays_on_the_short_arc(a: float, b: float, frac: float) -> None:
    tq = int(frac * S)
    _, _, yaw, r = _one(tq, [0, S], [0, 0], [0, 0], [a, b])
    assert r == OK
    assert -math.pi < yaw <= math.pi
    d_total = abs(float(wrap_rad(b - a)))
    d_a = abs(float(wrap_rad(yaw - a)))
    d_b = abs(float(wrap_rad(b - yaw)))
    assert d_a + d_b == pytest.approx(d_total, abs=1e-9)  # on the short arc between them


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=2, max_size=20), st.floats(0, 1))
def test_position_between_neighbours(xs: list[float], frac: float) -> None:
    t = np.arange(len(xs), dtype=np.int64) * S
    tq = int(frac * (len(xs) - 1) * S)
    x, _, _, r = _one(tq, t, xs, xs, [0.0] * len(xs), gap=2 * S)
    i = min(tq // S, len(xs) - 2)
    assert r == OK
    assert min(xs[i], xs[i + 1]) - 1e-9 <= x <= max(xs[i], xs[i + 1]) + 1e-9
