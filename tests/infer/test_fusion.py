"""The map->odom EKF: SE(2) helpers, convergence, gating, delayed fixes, restarts."""

from __future__ import annotations

import math
import random
from collections.abc import Set as AbstractSet

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.config.runtime import FusionConfig
from youbotloc.geometry import compose, inverse, wrap_angle
from youbotloc.infer.fusion import FixResult, OdomFusion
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
          outlier_at: AbstractSet[int] = frozenset()) -> list[FixResult]:
    """Drive a circle in odom; fixes are the true map pose (offset ⊕ odom) plus noise."""
    rng = rng or random.Random(1)
    results: list[FixResult] = []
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


# -- per-fix covariance, hand-worked -------------------------------------------------------
def test_per_fix_covariance_hand_worked_kalman_update() -> None:
    """Odometry at the origin makes H = I, so each axis is a 1-D Kalman filter.

    Init from z0 = 0 with sigma 0.2 m (var 0.04). A fix z1 = 0.5 with var 0.01:
    K = 0.04 / (0.04 + 0.01) = 0.8, x = 0.8 * 0.5 = 0.4, P = 0.04 * 0.01 / 0.05 = 0.008;
    d2 = 0.5**2 / 0.05 = 5 per axis on x and y (yaw innovation 0): 10 in all.
    """
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    r0 = np.diag([0.04, 0.04, 0.04])
    assert f.add_fix(0, Pose2D(0, 0, 0), r0, source="cnn").outcome == "init"
    res = f.add_fix(0, Pose2D(0.5, 0.5, 0.0), np.diag([0.01, 0.01, 0.01]), source="geometric")
    assert res.outcome == "accepted" and res.mahalanobis2 == pytest.approx(10.0)
    est = f.estimate()
    assert est is not None
    assert est.pose.x == pytest.approx(0.4) and est.pose.y == pytest.approx(0.4)
    assert est.covariance[0] == pytest.approx(0.008) and est.covariance[8] == pytest.approx(0.008)
    assert f.fix_accepted == {"cnn": 1, "geometric": 1}


def test_a_precise_fix_outweighs_the_config_cnn_covariance() -> None:
    """Without a covariance a fix uses the config's CNN sigma (0.1 m): var 0.01. After a
    geometric fix of var 1e-6 the state variance is about 1e-6, so a CNN fix 0.2 m away
    (d2 = 0.04 / (1e-6 + 0.01) = 3.9996 on x) moves it by K = 1e-6 / 0.010001 of 0.2 m."""
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    f.add_fix(0, Pose2D(1.0, 0, 0), np.diag([1e-6, 1e-6, 1e-6]), source="geometric")
    res = f.add_fix(0, Pose2D(1.2, 0, 0))
    assert res.outcome == "accepted"
    assert res.mahalanobis2 == pytest.approx(0.04 / (1e-6 + 0.01))
    est = f.estimate()
    assert est is not None and est.pose.x == pytest.approx(1.0 + 0.2 * 1e-6 / 0.010001)


# -- the finite-number gate --------------------------------------------------------------
@pytest.mark.parametrize("bad, reason", [
    (Pose2D(math.nan, 0, 0), "non_finite"), (Pose2D(0, math.inf, 0), "non_finite"),
    (Pose2D(0, 0, -math.inf), "non_finite"), (Pose2D(1e300, 0, 0), "absurd"),
    (Pose2D(0, -2e4, 0), "absurd")])
def test_bad_odometry_is_refused_counted_and_does_not_poison_later_poses(
        bad: Pose2D, reason: str) -> None:
    """0.1 s of NaN odometry used to leave every later fused pose NaN."""
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    f.add_fix(0, Pose2D(1.0, 2.0, 0.0))
    for i in range(1, 6):  # 0.1 s at 50 Hz
        est = f.add_odometry(i * 20_000_000, bad)
        assert est is not None and est.pose == Pose2D(1.0, 2.0, 0.0)
    assert f.odometry_rejected == {reason: 5}
    est = f.add_odometry(200_000_000, Pose2D(0.5, 0, 0))
    assert est is not None and est.pose.x == pytest.approx(1.5) and est.pose.y == 2.0
    assert all(math.isfinite(v) for v in est.covariance)


@pytest.mark.parametrize("z, cov, reason", [
    (Pose2D(math.nan, 0, 0), None, "non_finite"),
    (Pose2D(0, 0, math.inf), None, "non_finite"),
    (Pose2D(5e4, 0, 0), None, "absurd"),
    (Pose2D(0, 0, 0), np.diag([math.nan, 1, 1]), "non_finite"),
    (Pose2D(0, 0, 0), np.diag([-1.0, 1, 1]), "bad_covariance"),
    (Pose2D(0, 0, 0), np.array([[1, 2, 0], [0, 1, 0], [0, 0, 1.0]]), "bad_covariance"),
    (Pose2D(0, 0, 0), np.eye(2), "bad_covariance")])
def test_bad_fixes_are_refused_by_reason(z: Pose2D, cov: np.ndarray | None, reason: str) -> None:
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    res = f.add_fix(0, z, cov, source="geometric")
    assert (res.outcome, res.reason) == ("invalid", reason)
    assert f.fix_rejected == {"geometric": {reason: 1}}
    assert not f.initialized  # nothing bad got in, even as the first fix
    assert f.add_fix(0, Pose2D(1, 1, 0)).outcome == "init"


def test_the_filter_recovers_after_a_bad_fix() -> None:
    f = OdomFusion(FusionConfig())
    true = Pose2D(1.0, 2.0, -0.3)
    drive(f, true, 300)
    f.add_fix(300 * 20_000_000, Pose2D(math.nan, math.nan, math.nan))
    f.add_fix(300 * 20_000_000, Pose2D(1e9, 0, 0))
    drive(f, true, 100, t0=301 * 20_000_000)
    o = f.map_odom
    assert o is not None and abs(o.x - 1.0) < 0.05 and abs(o.y - 2.0) < 0.05
    assert f.fix_rejected["cnn"] == {"non_finite": 1, "absurd": 1}


def test_a_state_gone_non_finite_resets_once_with_a_warning(
        caplog: pytest.LogCaptureFixture) -> None:
    """An overflowing covariance (a huge odometry step inside the absurd bound) makes P inf:
    the filter drops its state, says so once, and the next fix starts it again."""
    f = OdomFusion(FusionConfig(odom_sigma_per_m=1e160, max_abs_m=1e4))
    f.add_odometry(0, Pose2D(0, 0, 0))
    f.add_fix(0, Pose2D(0, 0, 0))
    caplog.set_level("DEBUG")
    assert f.add_odometry(1, Pose2D(9000.0, 0, 0)) is None  # P = 1e320 * 9000 = inf
    assert f.add_odometry(2, Pose2D(0, 0, 0)) is None
    assert f.resets == 1 and not f.initialized
    assert sum("went non-finite (offset" in r.message for r in caplog.records) == 1
    assert f.add_fix(2, Pose2D(3, 0, 0)).outcome == "init"
    f.add_odometry(3, Pose2D(9000.0, 0, 0))
    assert f.resets == 2
    assert sum(r.levelname == "WARNING" and "non-finite" in r.message
               for r in caplog.records) == 1


def test_an_older_fix_of_the_same_path_is_out_of_order_others_are_not() -> None:
    f = OdomFusion(FusionConfig())
    for i in range(10):
        f.add_odometry(i * 10, Pose2D(0, 0, 0))
    f.add_fix(50, Pose2D(0, 0, 0), source="geometric")
    res = f.add_fix(40, Pose2D(0, 0, 0), source="geometric")
    assert (res.outcome, res.reason) == ("stale", "out_of_order")
    assert f.add_fix(30, Pose2D(0, 0, 0), source="cnn").outcome == "accepted"
    assert f.last_fix == (30, "cnn")


def test_estimate_at_a_capture_time_is_the_prior_for_that_frame() -> None:
    f = OdomFusion(FusionConfig())
    for i in range(11):
        f.add_odometry(i * 100, Pose2D(i * 0.1, 0, 0))
    assert f.estimate_at(500) is None  # no fix yet
    f.add_fix(0, Pose2D(2.0, 1.0, 0.0))
    at = f.estimate_at(550)
    assert at is not None and at.pose.x == pytest.approx(2.55) and at.pose.y == 1.0
    assert f.estimate_at(-10) is None


def test_cnn_rejections_between_accepted_geometric_fixes_never_restart_the_filter() -> None:
    f = OdomFusion(FusionConfig(reinit_after_rejects=3))
    f.add_odometry(0, Pose2D(0, 0, 0))
    g = np.diag([1e-4, 1e-4, 1e-5])
    f.add_fix(0, Pose2D(1, 1, 0), g, source="geometric")
    for _ in range(10):
        f.add_fix(0, Pose2D(4, 4, 0))  # a CNN far off: rejected
        f.add_fix(0, Pose2D(4, 4, 0))
        assert f.add_fix(0, Pose2D(1, 1, 0), g, source="geometric").outcome == "accepted"
    assert f.reinits == 0 and f.fix_rejected["cnn"]["gate"] == 20


finite_pose = st.builds(Pose2D, st.floats(-100, 100), st.floats(-100, 100), st.floats(-4, 4))
any_float = st.floats(allow_nan=True, allow_infinity=True)


@given(st.lists(st.tuples(st.booleans(), any_float, any_float, any_float), max_size=40))
def test_whatever_comes_in_the_output_is_finite(
        samples: list[tuple[bool, float, float, float]]) -> None:
    """Hypothesis: any mix of odometry and fixes with arbitrary floats (NaN, inf, 1e308)
    leaves a finite estimate, or none."""
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    for i, (is_fix, x, y, yaw) in enumerate(samples, 1):
        if is_fix:
            f.add_fix(i * 10, Pose2D(x, y, yaw))
        else:
            f.add_odometry(i * 10, Pose2D(x, y, yaw))
        est = f.estimate()
        if est is not None:
            assert all(math.isfinite(v) for v in (est.pose.x, est.pose.y, est.pose.yaw))
            assert all(math.isfinite(v) for v in est.covariance)


def test_a_biased_cnn_cannot_restart_a_filter_the_map_anchors() -> None:
    """Two geometric fixes 1.5 s apart (within history_s = 2 s), a CNN 1 m off at
    15 Hz: 21 CNN rejections in a row between them and more after, yet no restart; once the map
    has been silent for longer than history_s, the CNN may restart the filter."""
    f = OdomFusion(FusionConfig(reinit_after_rejects=3, history_s=2.0))
    g = np.diag([1e-4, 1e-4, 1e-5])
    step = 1_000_000_000 // 15
    t = 0
    for k in range(60):  # 4 s
        t = k * step
        f.add_odometry(t, Pose2D(0, 0, 0))
        if k % 22 == 0 and k <= 22:
            assert f.add_fix(t, Pose2D(1, 1, 0), g, source="geometric").outcome in (
                "init", "accepted")
        else:
            f.add_fix(t, Pose2D(2, 1, 0))
        if k < 52:  # up to 2 s after the last geometric fix (k = 22)
            assert f.reinits == 0, k
            o = f.map_odom
            assert o is not None and abs(o.x - 1.0) < 1e-3
    assert f.reinits >= 1  # the map went quiet: the CNN took over
    assert f.fix_rejected["cnn"]["gate"] >= 25


def test_a_precise_fix_takes_over_a_filter_that_rests_on_a_worse_path() -> None:
    """The filter rests on a CNN 0.7 m off (its covariance says 0.1 m / sqrt(n)); the first
    geometric fix (1 mm) is far beyond the gate but more precise than the state and from a
    path that does not hold the filter: it restarts the filter. A second geometric fix 0.7 m
    away from the first is then gated like any outlier."""
    f = OdomFusion(FusionConfig())
    f.add_odometry(0, Pose2D(0, 0, 0))
    for _ in range(20):
        f.add_fix(0, Pose2D(1.7, 1.0, 0.0))
    g = np.diag([1e-6, 1e-6, 1e-6])
    res = f.add_fix(0, Pose2D(1.0, 1.0, 0.0), g, source="geometric")
    assert res.outcome == "init" and res.mahalanobis2 > 16 and f.reinits == 1
    o = f.map_odom
    assert o is not None and (o.x, o.y) == (pytest.approx(1.0), pytest.approx(1.0))
    res = f.add_fix(0, Pose2D(1.7, 1.0, 0.0), g, source="geometric")
    assert (res.outcome, res.reason) == ("rejected", "gate") and f.reinits == 1
    # and the CNN, less precise than the state now, cannot take it back
    res = f.add_fix(0, Pose2D(1.7, 1.0, 0.0))
    assert res.outcome == "rejected" and f.reinits == 1
