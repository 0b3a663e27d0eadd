"""SimWorld: clocks, NTP answers, the base and arm models."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.sim.simctx import vclock
from youbotloc.clock import NS_PER_S, MonotonicClock, VirtualClock, s_to_ns
from youbotloc.config import loads_config
from youbotloc.config.arm import DEFAULT_POSES
from youbotloc.config.sim import SimConfig
from youbotloc.errors import ConfigError
from youbotloc.registry import DeviceContext
from youbotloc.sim.world import SIM_EPOCH_NS, STEP_NS, SimArmModel, SimWorld, _arc, get_world
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD


def world(**kw: Any) -> SimWorld:
    return SimWorld(SimConfig(**kw), clock=VirtualClock(SIM_EPOCH_NS))


def test_sim_epoch_is_2026_new_year() -> None:
    import datetime as dt
    t = dt.datetime.fromtimestamp(SIM_EPOCH_NS / NS_PER_S, tz=dt.timezone.utc)
    assert t == dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)


def test_remote_clock_has_the_configured_offset_and_drift() -> None:
    w = world(remote_clock_offset_s=-1.25, remote_clock_drift_ppm=40.0)
    assert w.remote_clock.name == "remote"
    assert w.true_offset_ns() == pytest.approx(-1.25e9, abs=1)
    vclock(w).advance(1000 * NS_PER_S)
    # 40 ppm over 1000 s is 40 ms
    assert w.true_offset_ns() == pytest.approx(-1.25e9 + 40e6, abs=2)
    t = w.clock.now_ns()
    assert w.remote_clock.to_base(w.remote_clock.from_base(t)) == pytest.approx(t, abs=2)


def test_remote_clock_reads_unix_time_over_a_real_monotonic_clock() -> None:
    import time
    w = SimWorld(SimConfig(remote_clock_offset_s=0.5), clock=MonotonicClock())
    unix_remote = w.remote_clock.now_ns()
    assert unix_remote - time.time_ns() == pytest.approx(0.5e9, abs=0.05e9)


def _ntp_offset(w: SimWorld, timeout_s: float = 1.0) -> tuple[int, int] | None:
    from youbotloc.timesync import sntp
    tr = w.ntp_transport()
    t1 = w.clock.now_ns()
    req = sntp.build_request(t1)
    data = tr.exchange(req, timeout_s)
    if data is None:
        return None
    t4 = w.clock.now_ns()
    rep = sntp.parse_reply(data, request=req)
    return sntp.offset_delay(t1, rep.t2_unix_ns, rep.t3_unix_ns, t4)


def test_ntp_reply_decodes_to_the_configured_offset() -> None:
    pytest.importorskip("youbotloc.timesync.sntp")
    w = world(remote_clock_offset_s=0.35, remote_clock_drift_ppm=0.0, network_delay_ms=2.0,
              network_jitter_ms=0.0)
    measured = _ntp_offset(w)
    assert measured is not None
    offset, delay = measured
    assert offset == pytest.approx(0.35e9, abs=1e3)  # ntp timestamp resolution only
    assert delay == pytest.approx(4e6, abs=1e3)  # 2 ms each way, the hold time excluded


def test_ntp_with_jitter_stays_within_half_the_delay_asymmetry() -> None:
    pytest.importorskip("youbotloc.timesync.sntp")
    w = world(remote_clock_offset_s=-2.0, remote_clock_drift_ppm=15.0, network_delay_ms=0.4,
              network_jitter_ms=0.3)
    errs = []
    for _ in range(50):
        measured = _ntp_offset(w)
        assert measured is not None
        offset, delay = measured
        errs.append(offset - w.true_offset_ns())
        assert abs(errs[-1]) <= delay / 2 + 1e3
        vclock(w).advance(NS_PER_S)
    assert np.std(errs) > 1e3  # jitter does show


def test_ntp_times_out_on_the_host_clock() -> None:
    pytest.importorskip("youbotloc.timesync.sntp")
    w = world(network_delay_ms=300.0, network_jitter_ms=0.0)
    t0 = w.clock.now_ns()
    assert _ntp_offset(w, timeout_s=0.5) is None
    assert w.clock.now_ns() - t0 == s_to_ns(0.5)


def test_ntp_exchange_from_a_thread_in_virtual_time() -> None:
    pytest.importorskip("youbotloc.timesync.sntp")
    w = world(network_delay_ms=5.0, network_jitter_ms=0.0)
    out = []
    ticks = []

    def client() -> None:
        with vclock(w).participant():
            out.append(_ntp_offset(w))

    def ticker() -> None:  # another participant, sleeping in 1 ms steps like a control loop
        with vclock(w).participant():
            for _ in range(100):
                w.clock.sleep(0.001)
                ticks.append(w.clock.now_ns())

    threads = [threading.Thread(target=ticker), threading.Thread(target=client)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(10)
    assert len(ticks) == 100
    assert out and out[0] is not None
    assert out[0][1] == pytest.approx(10e6, abs=1e3)


def test_zero_slip_wheels_reproduce_the_route() -> None:
    from youbotloc.youbot.mecanum import OdometryIntegrator
    w = world(wheel_slip=0.0)
    odo = OdometryIntegrator()
    odo.reset(w.base_pose(w.t0_ns))
    t = w.t0_ns
    for _ in range(3000):  # 60 s at 50 Hz
        angles, _ = w.base.wheels(t)
        pose = odo.update(tuple(angles))
        t += STEP_NS
    truth = w.base.pose(t - STEP_NS)
    assert math.hypot(pose.x - truth.x, pose.y - truth.y) < 0.01
    assert abs(math.remainder(pose.yaw - truth.yaw, 2 * math.pi)) < 0.005
    assert w.base.distance_m > 10


def test_base_queries_back_in_time_are_consistent() -> None:
    w = world()
    t = w.t0_ns + s_to_ns(30.0)
    late = w.base_pose(t)
    early = w.base_pose(t - s_to_ns(5.0))
    assert w.base_pose(t) == late
    fresh = world()
    assert fresh.base_pose(t - s_to_ns(5.0)) == early
    a1, _ = w.base.wheels(t - s_to_ns(2.5))
    a2, _ = fresh.base.wheels(t - s_to_ns(2.5))
    np.testing.assert_allclose(a1, a2)


def test_velocity_commands_take_over_and_time_out() -> None:
    w = world(route="none")
    t0 = w.t0_ns
    assert w.base_pose(t0 + s_to_ns(1.0)) == w.base_pose(t0)
    w.base.command(0.2, 0.0, 0.0, t0 + s_to_ns(1.0))
    p = w.base_pose(t0 + s_to_ns(1.4))  # still commanded (timeout 0.5 s)
    assert p.x > 0.03
    stopped = w.base_pose(t0 + s_to_ns(3.0))
    assert w.base_pose(t0 + s_to_ns(4.0)) == stopped
    assert w.base.twist(t0 + s_to_ns(3.5)) == (0.0, 0.0, 0.0)
    assert stopped.x < 0.2 * 0.5 + 0.06  # drove about the timeout's worth


def test_commanded_base_turns_and_stays_inside_the_room() -> None:
    w = world(route="none")
    t = w.t0_ns
    for _ in range(400):  # 40 s of full speed sideways, refreshed every 0.1 s
        w.base.command(0.0, 1.0, 0.0, t)
        t += s_to_ns(0.1)
    p = w.base_pose(t)
    assert w.scene.contains(p.x, p.y, 0.3)
    w2 = world(route="none")
    w2.base.command(0.0, 0.0, 0.5, w2.t0_ns)
    for k in range(1, 30):
        w2.base.command(0.0, 0.0, 0.5, w2.t0_ns + k * s_to_ns(0.1))
    yaw = w2.base_pose(w2.t0_ns + s_to_ns(2.9)).yaw
    assert 1.0 < yaw < 1.5  # 0.5 rad/s for ~2.9 s, with a short acceleration ramp


def test_command_hands_the_route_over_without_a_jump() -> None:
    w = world()
    t = w.t0_ns + s_to_ns(20.0)
    before = w.base_pose(t)
    w.base.command(0.0, 0.0, 0.0, t)
    after = w.base_pose(t + STEP_NS)
    assert math.hypot(after.x - before.x, after.y - before.y) < 0.02


def test_arm_moves_at_limited_speed_and_stays_in_limits() -> None:
    start = DEFAULT_POSES["viewing"]
    arm = SimArmModel(start, 0, max_speed_rad_s=0.5)
    target = np.array(start) + [0.5, -0.25, 0.1, 0.0, -1.0]
    arm.command(target, 0)
    q1, dq1 = arm.state(s_to_ns(0.5))
    np.testing.assert_allclose(q1 - start, [0.25, -0.25, 0.1, 0.0, -0.25], atol=1e-12)
    np.testing.assert_allclose(dq1, [0.5, 0.0, 0.0, 0.0, -0.5])
    q2, dq2 = arm.state(s_to_ns(2.0))
    np.testing.assert_allclose(q2, target)
    assert not dq2.any()
    # targets beyond the limits are clamped to them
    arm.command([100.0, -100.0, 100.0, 100.0, -100.0], s_to_ns(2.0))
    q3, _ = arm.state(s_to_ns(100.0))
    lim = np.array(DRIVER_LIMITS_RAD)
    np.testing.assert_allclose(q3, [lim[0, 1], lim[1, 0], lim[2, 1], lim[3, 1], lim[4, 0]])
    for t in np.linspace(0, 100, 57):
        q, _ = arm.state(s_to_ns(float(t)))
        assert np.all(q >= lim[:, 0] - 1e-12) and np.all(q <= lim[:, 1] + 1e-12)


def test_arm_stop_and_reset() -> None:
    arm = SimArmModel(DEFAULT_POSES["viewing"], 0, max_speed_rad_s=1.0)
    arm.command(np.array(DEFAULT_POSES["viewing"]) + [0.5, 0.5, 0.5, 0.1, 0.5], 0)
    arm.stop(s_to_ns(0.3))
    held, _ = arm.state(s_to_ns(5.0))
    np.testing.assert_allclose(held - DEFAULT_POSES["viewing"], [0.3, 0.3, 0.3, 0.1, 0.3],
                               atol=1e-9)
    arm.reset(DEFAULT_POSES["rest"], s_to_ns(5.0))
    np.testing.assert_allclose(arm.state(s_to_ns(6.0))[0], DEFAULT_POSES["rest"])


def test_camera_pose_follows_base_and_arm() -> None:
    w = world()
    t = w.t0_ns + s_to_ns(10.0)
    cam = w.camera_pose(t)
    base = w.base_pose(t)
    # the viewing pose puts the camera about 0.4 m up, ahead of the base centre, looking ahead
    assert cam[2, 3] == pytest.approx(0.41, abs=0.03)
    ahead = (cam[0, 3] - base.x) * math.cos(base.yaw) + (cam[1, 3] - base.y) * math.sin(base.yaw)
    assert 0.2 < ahead < 0.6
    assert math.atan2(cam[1, 2], cam[0, 2]) == pytest.approx(base.yaw, abs=0.05)
    right = w.camera_pose(t, 0.12)
    np.testing.assert_allclose(right[:3, 3] - cam[:3, 3], cam[:3, 0] * 0.12)
    with w.lock:
        w.arm.command(np.array(DEFAULT_POSES["viewing"]) + [0.5, 0, 0, 0, 0], t)
    moved = w.camera_pose(t + s_to_ns(2.0))
    assert not np.allclose(moved[:3, :3], w.camera_pose(t)[:3, :3])


def test_exposure_swings_by_the_configured_amount() -> None:
    w = world(exposure_variation=0.1)
    g = [w.exposure(w.t0_ns + s_to_ns(t)) for t in range(0, 600, 3)]
    assert 0.88 < min(g) < 0.97 and 1.03 < max(g) < 1.12
    flat = world(exposure_variation=0.0)
    assert all(flat.exposure(flat.t0_ns + s_to_ns(t)) == 1.0 for t in (0.0, 7.0, 100.0))


def test_get_world_is_shared_and_uses_the_start_pose() -> None:
    cfg = loads_config("arm: {plugin: sim, params: {start_pose: rest}}\n")
    ctx = DeviceContext(cfg, VirtualClock(SIM_EPOCH_NS))
    w = get_world(ctx)
    assert get_world(ctx) is w
    np.testing.assert_allclose(w.arm_q(), DEFAULT_POSES["rest"])
    bad = loads_config("arm: {plugin: sim, params: {start_pose: nowhere}}\n")
    with pytest.raises(ConfigError, match="start_pose"):
        get_world(DeviceContext(bad, VirtualClock(SIM_EPOCH_NS)))



@settings(max_examples=150, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-10, 10), st.floats(-1, 1), st.floats(-1, 1),
       st.floats(-3, 3), st.floats(0.0, 2.0))
def test_arc_is_the_exact_integral_of_a_constant_twist(x: float, y: float, a: float, vx: float,
                                                       vy: float, w: float, dt: float) -> None:
    got = _arc((x, y, a), (vx, vy, w), dt)
    # fine Euler midpoint integration as the reference
    n = 2000
    px, py, pa = x, y, a
    h = dt / n
    for _ in range(n):
        am = pa + w * h / 2
        px += (math.cos(am) * vx - math.sin(am) * vy) * h
        py += (math.sin(am) * vx + math.cos(am) * vy) * h
        pa += w * h
    assert got == pytest.approx((px, py, pa), abs=1e-6)
