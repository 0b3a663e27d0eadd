"""The map->odom EKF: SE(2) helpers, convergence, gating, delayed fixes, restarts."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.config.runtime import FusionConfig
from youbotloc.geometry import compose, inverse, wrap_angle
from youbotloc.infer.fusion import OdomFusion
from youbotloc.types import Pose2D

coord = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)
poses = st.builds(Pose2D, coord, coord, angle)


def close(a: Pose2D, b: Pose2D, tol: float = 1e-9) -> bool:
    return (abs(a.x - b.x) < tol and abs(a.y - b.y) < tol
            and abs(wrap_angle(a.yaw - b.yaw)) < tol)


@given(poses)
def test_inverse_composes_to_identity(a: Pose2D) -> None:
    assert close(compose(a, inverse(a)), Pose2D(0, 0, 0), 1e-7)
    assert close(compose(inverse(a), a), Pose2D(0, 0, 0), 1e-7)


@given(poses, poses, poses)
def test_compose_is_associative(a: Pose2D, b: Pose2D, c: Pose2D) -> None:
    assert close(compose(compose(a, b), c), compose(a, compose(b, c)), 1e-6)


@given(angle)
def test_wrap_angle_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


def test_compose_hand_worked() -> None:
    # robot at (1, 2) facing +y; a point 1 m ahead of it is at (1, 3)
    assert close(compose(Pose2D(1, 2, math.pi / 2), Pose2D(1, 0, 0)), Pose2D(1, 3, math.pi / 2))


def drive(f: OdomFusion, true_offset: Pose2D, steps: int, *, fix_every: int = 5,
          noise: float = 0.05, rng: random.Random | None = None, t0: int = 0,
          outlier_at: set[int] = frozenset()) -> list:  # type: ignore[assignment]
    """Drive a circle in odom; fixes are the true map pose (offset ⊕ odom) plus noise."""
    rng = rng or random.Random(1)
    results = []
    for i in range(steps):
        t = t0 + i * 20_000_000  # 50 Hz
        odom = Pose2D(2.0 * math.cos(i * 0.01), 2.0 * math.sin(i * 0.01), i * 0.01 + math.pi / 2)
        f.add_odometry(t, odom)
        if i % fix_every == 0:
            truth = compose(true_offset, odom)
            z = Pose2D(truth.x + rng.gauss(0, noise), truth.y + rng.gauss(0, noise),
                       truth.yaw + rng.gauss(0, noise / 2))
            if i in outlier_at:
                z = Pose2D(truth.x + 3.0, truth.y - 2.0, truth.yaw + 1.0)
            results.append(f.add_fix(t, z))
    return results


def test_converges_to_the_true_offset() -> None:
    f = OdomFusion(FusionConfig())
    true = Pose2D(3.0, -1.0, 0.7)
    assert f.estimate() is None
    res = drive(f, true, 1500)
    assert res[0].outcome == "init"
    assert sum(r.outcome == "accepted" for r in res) > 0.95 * (len(res) - 1)
    o = f.map_odom
    assert o is not None
    assert abs(o.x - true.x) < 0.03 and abs(o.y - true.y) < 0.03
    assert abs(wrap_angle(o.yaw - true.yaw)) < 0.02
    est = f.estimate()
    assert est is not None
    assert close(est.pose, compose(o, est.odom), 1e-9)
    cov = np.array(est.covariance).reshape(3, 3)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    # fused is much tighter than one fix
    assert cov[0, 0] < FusionConfig().cnn_sigma_xy_m ** 2


def test_outliers_are_rejected_and_do_not_move_the_estimate() -> None:
    f = OdomFusion(FusionConfig())
    true = Pose2D(1.0, 2.0, -0.3)
    drive(f, true, 500)
    before = f.map_odom
    res = drive(f, true, 50, fix_every=5, t0=500 * 20_000_000, outlier_at={0, 10, 20})
    rejected = [r for r in res if r.outcome == "rejected"]
    assert len(rejected) == 3 and all(r.mahalanobis2 > 16 for r in rejected)
    assert f.rejected == 3
    after = f.map_odom
    assert before is not None and after is not None
    assert abs(after.x - before.x) < 0.05 and abs(after.y - before.y) < 0.05


def test_restarts_after_many_rejections_in_a_row() -> None:
    f = OdomFusion(FusionConfig(reinit_after_rejects=3))
    drive(f, Pose2D(0, 0, 0), 300)
    moved = Pose2D(5.0, 5.0, 2.0)  # the robot was carried elsewhere
    res = drive(f, moved, 30, fix_every=5, t0=300 * 20_000_000, noise=0.0)
    assert [r.outcome for r in res[:3]] == ["rejected", "rejected", "init"]
    assert f.reinits == 1
    o = f.map_odom
    assert o is not None and abs(o.x - 5.0) < 1e-6 and abs(wrap_angle(o.yaw - 2.0)) < 1e-6


def test_a_late_fix_is_placed_at_its_capture_time() -> None:
    f = OdomFusion(FusionConfig())
    for i in range(101):  # straight along +x at 1 m/s, 100 Hz
        f.add_odometry(i * 10_000_000, Pose2D(i * 0.01, 0.0, 0.0))
    f.add_fix(0, Pose2D(10.0, 0.0, 0.0))  # at t=0 the robot was at map x=10 -> offset 10
    # a fix taken at 0.5 s (odom x = 0.5) arrives now, when odom is already at x = 1.0
    res = f.add_fix(500_000_000, Pose2D(10.5, 0.0, 0.0))
    assert res.outcome == "accepted" and res.mahalanobis2 < 1e-9
    est = f.estimate()
    assert est is not None and abs(est.pose.x - 11.0) < 1e-9


def test_interpolates_yaw_the_short_way() -> None:
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, math.pi - 0.1))
    f.add_odometry(100, Pose2D(0, 0, -math.pi + 0.1))
    assert f.add_fix(50, Pose2D(0, 0, math.pi)).outcome == "init"
    o = f.map_odom
    assert o is not None and abs(wrap_angle(o.yaw)) < 1e-9


def test_fixes_without_or_before_odometry() -> None:
    f = OdomFusion(FusionConfig(history_s=1.0))
    assert f.add_fix(0, Pose2D(0, 0, 0)).outcome == "no_odometry"
    for i in range(300):
        f.add_odometry(i * 10_000_000, Pose2D(0, 0, 0))
    assert f.add_fix(100_000_000, Pose2D(0, 0, 0)).outcome == "too_old"


def test_uncertainty_grows_with_distance_only() -> None:
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    f.add_fix(0, Pose2D(0, 0, 0))
    p0 = f.estimate()
    f.add_odometry(1_000_000_000, Pose2D(0, 0, 0))  # standing still
    p1 = f.estimate()
    f.add_odometry(2_000_000_000, Pose2D(1.0, 0, 0))  # 1 m
    p2 = f.estimate()
    assert p0 is not None and p1 is not None and p2 is not None
    assert p1.covariance[0] == pytest.approx(p0.covariance[0])
    sigma = FusionConfig().odom_sigma_per_m
    # x is along the motion: no lever arm from the yaw uncertainty
    assert p2.covariance[0] == pytest.approx(p0.covariance[0] + sigma ** 2, rel=1e-6)
    assert p2.covariance[4] > p2.covariance[0]  # y gets the yaw uncertainty times 1 m


def test_stale_odometry_stamps_are_ignored() -> None:
    f = OdomFusion(FusionConfig())
    f.add_odometry(100, Pose2D(1, 0, 0))
    f.add_odometry(50, Pose2D(9, 9, 9))
    f.add_fix(100, Pose2D(1, 0, 0))
    est = f.estimate()
    assert est is not None and est.odom == Pose2D(1, 0, 0)
