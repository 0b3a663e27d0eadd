"""Routes: shape, smoothness, consistency of pose and twist, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.config.sim import SimConfig
from youbotloc.geometry import wrap_angle
from youbotloc.sim.route import Route, _progress, loop, make_route, shuttle


def _sample(route: Route, t_end: float, dt: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    ts = np.arange(0.0, t_end, dt)
    poses = [route.pose(t) for t in ts]
    return ts, np.array([[p.x, p.y, p.yaw] for p in poses])


def test_shuttle_stays_on_the_path_and_reaches_both_ends() -> None:
    sim = SimConfig()
    route = make_route(sim)
    assert route is not None
    start = route.start
    assert (start.x, start.y, start.yaw) == pytest.approx((0.0, -sim.path_width_m / 2, 0.0))
    _, p = _sample(route, 400.0)
    assert p[:, 0].min() == pytest.approx(0.0, abs=1e-6)
    assert p[:, 0].max() == pytest.approx(sim.path_length_m, abs=1e-6)
    assert p[:, 1].min() >= -sim.path_width_m / 2 - 1e-9
    assert p[:, 1].max() <= sim.path_width_m / 2 + 1e-9
    # all three lanes are driven, and the corridor is seen in both directions
    for lane in (-0.75, 0.0, 0.75):
        assert np.any(np.abs(p[:, 1] - lane) < 1e-6)
    assert np.any(np.abs(p[:, 2]) < 0.4) and np.any(np.abs(p[:, 2]) > math.pi - 0.4)


def test_route_speed_and_yaw_rate_are_limited() -> None:
    sim = SimConfig(speed_m_s=0.4, yaw_rate_rad_s=0.5)
    route = make_route(sim)
    assert route is not None
    dt = 0.05
    ts, p = _sample(route, 300.0, dt)
    step = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])) / dt
    dyaw = np.abs(np.remainder(np.diff(p[:, 2]) + math.pi, 2 * math.pi) - math.pi) / dt
    assert step.max() <= sim.speed_m_s * 1.02
    assert step.max() > sim.speed_m_s * 0.9  # it does cruise at the configured speed
    assert dyaw.max() <= sim.yaw_rate_rad_s * 1.05


def test_twist_is_the_derivative_of_the_pose() -> None:
    route = make_route(SimConfig(seed=3))
    assert route is not None
    h = 1e-4
    for t in np.linspace(0.5, 600.0, 97):
        p0, p1 = route.pose(t - h), route.pose(t + h)
        _, (vx, vy, wz) = route.state(t)
        wx, wy = (p1.x - p0.x) / (2 * h), (p1.y - p0.y) / (2 * h)
        yaw = route.pose(t).yaw
        c, s = math.cos(yaw), math.sin(yaw)
        assert vx == pytest.approx(c * wx + s * wy, abs=1e-4)
        assert vy == pytest.approx(-s * wx + c * wy, abs=1e-4)
        assert wz == pytest.approx(wrap_angle(p1.yaw - p0.yaw) / (2 * h), abs=1e-4)


def test_routes_are_deterministic_per_seed() -> None:
    a, b, c = (make_route(SimConfig(seed=s)) for s in (5, 5, 6))
    assert a is not None and b is not None and c is not None
    _, pa = _sample(a, 300.0)
    _, pb = _sample(b, 300.0)
    _, pc = _sample(c, 300.0)
    np.testing.assert_array_equal(pa, pb)
    assert np.abs(pa - pc).max() > 0.05


def test_route_repeats_after_its_duration() -> None:
    route = shuttle(SimConfig(), np.random.default_rng(0), laps=1)
    for t in (0.0, 3.3, 17.0):
        p, q = route.pose(t), route.pose(t + route.duration)
        assert (q.x, q.y) == pytest.approx((p.x, p.y), abs=1e-9)
        assert wrap_angle(q.yaw - p.yaw) == pytest.approx(0.0, abs=1e-9)


def test_loop_goes_round_the_rectangle() -> None:
    sim = SimConfig(route="loop")
    route = loop(sim, np.random.default_rng(1), laps=1)
    _, p = _sample(route, route.duration, 0.1)
    hw = sim.path_width_m / 2
    for cx, cy in ((0, -hw), (sim.path_length_m, -hw), (sim.path_length_m, hw), (0, hw)):
        assert np.min(np.hypot(p[:, 0] - cx, p[:, 1] - cy)) < 1e-3
    assert route.length_m() == pytest.approx(2 * (sim.path_length_m + sim.path_width_m))


def test_route_none_gives_no_route() -> None:
    assert make_route(SimConfig(route="none")) is None


@settings(max_examples=200, deadline=None)
@given(st.floats(0.5, 200.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_progress_is_monotone_and_integrates_its_rate(duration: float, f: float,
                                                     g: float) -> None:
    ramp = min(1.0, duration / 2)
    t1, t2 = sorted((f * duration, g * duration))
    p1, r1 = _progress(t1, duration, ramp)
    p2, _ = _progress(t2, duration, ramp)
    assert 0.0 <= p1 <= p2 + 1e-12 and p2 <= 1.0
    assert r1 >= 0.0
    h = 1e-6 * duration
    if h < t1 < duration - h:
        hi, lo = _progress(t1 + h, duration, ramp)[0], _progress(t1 - h, duration, ramp)[0]
        num = (hi - lo) / (2 * h)
        assert r1 == pytest.approx(num, rel=1e-3, abs=1e-6)
    assert _progress(duration, duration, ramp)[0] == 1.0


@given(st.floats(-1e4, 1e4))
def test_wrap_angle_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-6)
