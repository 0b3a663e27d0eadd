"""The synchronised trajectory: limits respected, joints together, straight in joint space."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.arm_pose.planner import plan_move

angles = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=5, max_size=5)
speeds = st.floats(0.05, 3.0)
accels = st.floats(0.1, 20.0)


@settings(max_examples=150, deadline=None)
@given(angles, angles, speeds, accels)
def test_endpoints_limits_and_synchronisation(q0: list[float], q1: list[float], v: float,
                                             a: float) -> None:
    traj = plan_move(q0, q1, v, a)
    assert np.allclose(traj.sample(0.0), q0)
    assert np.allclose(traj.sample(traj.duration_s), q1)
    assert np.allclose(traj.sample(traj.duration_s + 5.0), q1)
    t = np.linspace(0.0, traj.duration_s, 2001)
    qs = traj.sample(t)
    assert qs.shape == (2001, 5)
    if traj.duration_s == 0:
        return
    dt = t[1] - t[0]
    vel = np.diff(qs, axis=0) / dt
    assert np.max(np.abs(vel)) <= v * (1 + 1e-6) + 1e-9
    acc = np.diff(traj.velocity_scale(t)) / dt
    assert np.max(np.abs(acc)) * np.max(np.abs(np.subtract(q1, q0))) <= a * (1 + 1e-3) + 1e-6
    # synchronised: every moving joint has done the same fraction of its move at every time
    delta = np.subtract(q1, q0)
    moving = np.abs(delta) > 1e-9
    frac = (qs[:, moving] - np.asarray(q0)[moving]) / delta[moving]
    assert np.allclose(frac, frac[:, :1], atol=1e-9)
    # never leaves the box spanned by start and target
    lo, hi = np.minimum(q0, q1), np.maximum(q0, q1)
    assert np.all(qs >= lo - 1e-12) and np.all(qs <= hi + 1e-12)


@settings(max_examples=100, deadline=None)
@given(angles, angles, speeds, accels)
def test_fastest_joint_reaches_the_speed_limit_on_long_moves(q0: list[float], q1: list[float],
                                                             v: float, a: float) -> None:
    traj = plan_move(q0, q1, v, a)
    d = float(np.max(np.abs(np.subtract(q1, q0))))
    if d > v * v / a + 1e-6:  # long enough to cruise
        assert np.isclose(max(traj.peak_speed_rad_s), v)
        assert np.isclose(traj.duration_s, d / v + v / a)


def test_per_joint_speed_limits() -> None:
    traj = plan_move([0] * 5, [1, 1, 1, 1, 1], [1.0, 1.0, 0.25, 1.0, 1.0], 100.0)
    assert np.isclose(max(traj.peak_speed_rad_s), 0.25)
    assert traj.duration_s > 4.0


def test_zero_move_has_zero_duration() -> None:
    traj = plan_move([1, 2, 3, 4, 5], [1, 2, 3, 4, 5], 0.5, 1.0)
    assert traj.duration_s == 0.0
    assert np.allclose(traj.sample(1.0), [1, 2, 3, 4, 5])


def test_bad_input() -> None:
    with pytest.raises(ValueError):
        plan_move([0] * 5, [0] * 4, 0.5, 1.0)
    with pytest.raises(ValueError):
        plan_move([0] * 5, [1] * 5, 0.0, 1.0)
    with pytest.raises(ValueError):
        plan_move([0] * 5, [float("inf")] * 5, 0.5, 1.0)
