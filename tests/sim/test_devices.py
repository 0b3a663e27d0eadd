"""The ``sim`` plugins through the registry: base odometry drift, arm motion, a whole run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.fakes.waiting import wait_until
from tests.sim.simctx import SMALL_CAM, drive, err, make
from youbotloc import registry
from youbotloc.clock import MonotonicClock, Rate, VirtualClock, s_to_ns
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.jointarm import JointArm
from youbotloc.drivers.wheelbase import RawWheels, WheelBase, WheelBaseConfig
from youbotloc.errors import ConfigError, DeviceIOError, SafetyError
from youbotloc.registry import DeviceContext
from youbotloc.sim.arm import SimArm
from youbotloc.sim.base import SimBase
from youbotloc.sim.camera import SimCamera
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD, GEAR_RATIOS, INVERTED
from youbotloc.youbot.motors import rad_to_ticks


def test_registry_makes_the_sim_plugins() -> None:
    ctx = make()
    assert isinstance(registry.create("base", ctx.config.base, ctx), SimBase)
    assert isinstance(registry.create("arm", ctx.config.arm, ctx), SimArm)
    cam = registry.create("camera", PluginSpec("sim", SMALL_CAM), ctx)
    assert isinstance(cam, SimCamera)
    assert (cam.intrinsics.width, cam.intrinsics.height) == (168, 94)


def test_bad_params_name_the_key() -> None:
    ctx = make()
    with pytest.raises(ConfigError, match="fps"):
        registry.create("camera", PluginSpec("sim", {"fps": -1}), ctx)
    with pytest.raises(ConfigError, match="colour"):
        registry.create("camera", PluginSpec("sim", {"colour": 1}), ctx)
    with pytest.raises(ConfigError, match="stereo"):
        registry.create("camera", PluginSpec("sim", {"stereo": True, "eye": "right"}), ctx)
    # larger than the ZED's 2K side-by-side frame (4416 x 1242): refused before any allocation
    with pytest.raises(ConfigError, match="resolution.*largest mode"):
        registry.create("camera", PluginSpec("sim", {"resolution": [200000, 100000]}), ctx)
    with pytest.raises(ConfigError, match="wheel_radius_m"):
        registry.create("base", PluginSpec("sim", {"wheel_radius_m": 0}), ctx)


def test_base_samples_are_stamped_on_the_remote_clock_and_truth_on_the_host() -> None:
    ctx = make(remote_clock_offset_s=0.35, remote_clock_drift_ppm=0.0)
    _, samples = drive(ctx, 1.0)
    s = samples[-1]
    assert s.clock == "remote" and s.odometry.clock == "remote"
    assert s.ground_truth_clock == ctx.clock.name and s.ground_truth_t_ns is not None
    assert s.t_ns - s.ground_truth_t_ns == s_to_ns(0.35)
    assert s.ground_truth_t_ns == ctx.clock.now_ns()
    assert all(-(1 << 31) <= t < (1 << 31) for t in s.wheels.ticks)


def test_odometry_drifts_and_the_drift_grows_with_distance() -> None:
    ctx = make(wheel_slip=0.02, encoder_noise_ticks=2.0)
    base, samples = drive(ctx, 120.0, hz=25.0)
    world = base.world
    assert world.base.distance_m > 25
    early = [err(s)[0] for s in samples[: len(samples) // 10]]
    late = [err(s)[0] for s in samples[-len(samples) // 10:]]
    assert max(early) < 0.2
    assert np.mean(late) > 3 * np.mean(early)
    assert np.mean(late) > 0.05  # visibly off after tens of metres


def test_no_slip_no_noise_gives_near_exact_odometry() -> None:
    ctx = make(wheel_slip=0.0, encoder_noise_ticks=0.0)
    _, samples = drive(ctx, 120.0, hz=25.0)
    worst = max(err(s)[0] for s in samples)
    worst_yaw = max(err(s)[1] for s in samples)
    assert worst < 0.01 and worst_yaw < 0.005


def test_encoder_counters_wrap_like_int32_and_odometry_does_not_notice() -> None:
    ctx = make(wheel_slip=0.0, encoder_noise_ticks=0.0)
    base = registry.create("base", ctx.config.base, ctx)
    # driving forward LF and LB count down, RF and RB up (mecanum inverse kinematics)
    edge = (1 << 31) - 50_000
    base._offsets = [-edge, edge, -edge, edge]
    rate = Rate(ctx.clock, 50.0)
    wraps = 0
    prev = base.read().wheels.ticks
    for _ in range(1000):
        rate.sleep()
        s = base.read()
        wraps += sum(abs(a - b) > 1 << 31 for a, b in zip(prev, s.wheels.ticks))
        prev = s.wheels.ticks
    assert wraps == 4
    assert err(s)[0] < 0.01


def test_velocity_commands_drive_the_base_and_time_out() -> None:
    ctx = make(route="none")
    base = registry.create("base", PluginSpec("sim", {"command_timeout_s": 0.3}), ctx)
    s0 = base.read()
    rate = Rate(ctx.clock, 20.0)
    for _ in range(40):  # 2 s forward at 0.25 m/s
        base.set_velocity(0.25, 0.0, 0.0)
        rate.sleep()
    s1 = base.read()
    assert s1.ground_truth.x - s0.ground_truth.x == pytest.approx(0.5, abs=0.05)
    assert s1.odometry.vx == pytest.approx(0.25, rel=0.1)
    ctx.clock.sleep(2.0)  # no more commands: it stops after the timeout
    s2 = base.read()
    ctx.clock.sleep(1.0)
    s3 = base.read()
    assert s3.ground_truth == s2.ground_truth
    assert s2.ground_truth.x - s1.ground_truth.x < 0.25 * 0.3 + 0.05
    with pytest.raises(SafetyError):
        base.set_velocity(float("nan"), 0, 0)
    with pytest.raises(SafetyError):
        base.set_velocity(5.0, 0, 0)


def test_sim_arm_moves_toward_the_target_at_limited_speed() -> None:
    ctx = make()
    arm = registry.create("arm", PluginSpec("sim", {"max_speed_rad_s": 0.4}), ctx)
    with arm:
        j0 = arm.read()
        assert j0.clock == "remote" and j0.calibrated
        target = list(j0.position_rad)
        target[1] += 0.8
        target[2] -= 0.2
        arm.command_positions(target)
        ctx.clock.sleep(1.0)
        j1 = arm.read()
        # angles come through integer encoder ticks (joint 2: 99 312.7 ticks/rad, joint 3:
        # 63 662.0, reference §4.1): within one tick of the true motion
        assert j1.position_rad[1] - j0.position_rad[1] == pytest.approx(0.4, abs=1 / 99312)
        assert j1.position_rad[2] == pytest.approx(target[2], abs=0.5 / 63662)
        # and velocities through integer motor rpm: 0.4 rad/s * 156 * 60 / 2 pi = 595.9 -> 596
        assert j1.velocity_rad_s[1] == pytest.approx(596 * 2 * math.pi / 60 / 156, abs=1e-12)
        ctx.clock.sleep(1.5)
        assert arm.read().position_rad == pytest.approx(target, abs=1e-5)
        lims = arm.limits()
        assert lims == DRIVER_LIMITS_RAD
        # the driver's hard tick-limit check: refused, nothing sent
        with pytest.raises(SafetyError, match="arm_joint_1: set-point .* outside the tick"):
            arm.command_positions([lo - 1 for lo, _ in lims])
        ctx.clock.sleep(1.0)
        assert arm.read().position_rad == pytest.approx(target, abs=1e-5)
        arm.command_positions([lo for lo, _ in lims])  # the limits themselves are allowed
        ctx.clock.sleep(30.0)
        q = arm.read().position_rad
        assert q == pytest.approx([lo for lo, _ in lims], abs=1e-12)
        with pytest.raises(SafetyError):
            arm.command_positions([0.0] * 4)
    with pytest.raises(DeviceIOError, match="not open"):
        arm.read()


def _check_runs_driver_code(sim: type, driver: type, shared: tuple[str, ...],
                            hooks: set[str]) -> None:
    """``sim``'s ``shared`` methods are ``driver``'s own; it defines only ``hooks``."""
    for name in shared:
        assert getattr(sim, name) is getattr(driver, name), name
    overridden = {n for n, v in vars(sim).items()
                  if callable(v) and not n.startswith("__") and not isinstance(v, type)}
    assert overridden == hooks


def test_the_sim_arm_runs_the_real_driver_code() -> None:
    _check_runs_driver_code(
        SimArm, JointArm, ("read", "command_positions", "stop", "limits", "is_calibrated",
                           "open", "close", "ticks_to_rad", "rad_to_ticks", "_log_faults"),
        {"_read_raw", "_send_ticks", "_hold", "_read_calibrated", "_open_backend",
         "_close_backend", "describe"})
    ctx = make(remote_clock_offset_s=0.25, remote_clock_drift_ppm=0.0)
    arm = registry.create("arm", ctx.config.arm, ctx)
    j = arm.read()
    assert j.clock == "remote" and j.t_ns - ctx.clock.now_ns() == s_to_ns(0.25)
    # the viewing pose as the encoders count it: ticks = rad_to_ticks(q), then back
    view = ctx.config.arm_poses["viewing"]
    raw = arm._read_raw()
    assert raw.ticks == tuple(rad_to_ticks(q, g, inv)
                              for q, g, inv in zip(view, GEAR_RATIOS, INVERTED))
    assert j.calibrated and j.error_flags == (0,) * 5


def test_arm_driver_creation_does_not_move_the_arm() -> None:
    ctx = make()
    arm = registry.create("arm", ctx.config.arm, ctx)
    arm.command_positions(ctx.config.arm_poses["candle"])
    ctx.clock.sleep(20.0)
    registry.create("arm", ctx.config.arm, ctx)  # e.g. a second command opening it again
    assert arm.read().position_rad == pytest.approx(ctx.config.arm_poses["candle"], abs=1e-5)


def _run_once(seed: int) -> tuple[list, list]:
    ctx = make(seed=seed, frame_drop_prob=0.1, frame_jitter_ms=3.0)
    base = registry.create("base", ctx.config.base, ctx)
    cam = registry.create("camera", PluginSpec("sim", {"fps": 15, **SMALL_CAM}), ctx)
    samples, frames = [], []
    assert isinstance(ctx.clock, VirtualClock)
    with ctx.clock.participant():
        cam.open()
        rate = Rate(ctx.clock, 30.0)
        seq = -1
        for _ in range(60):
            samples.append(base.read())
            f = cam.latest(0.0, newer_than=seq)
            if f is not None:
                frames.append(f)
                seq = f.seq
            rate.sleep()
        cam.close()
    return samples, frames


def test_a_whole_run_is_deterministic_given_the_seed() -> None:
    (s1, f1), (s2, f2), (s3, _) = _run_once(4), _run_once(4), _run_once(5)
    assert [s.wheels.ticks for s in s1] == [s.wheels.ticks for s in s2]
    assert [s.odometry for s in s1] == [s.odometry for s in s2]
    assert [(f.t_ns, f.seq, f.dropped_before) for f in f1] == [
        (f.t_ns, f.seq, f.dropped_before) for f in f2]
    for a, b in zip(f1, f2):
        np.testing.assert_array_equal(a.image, b.image)
    assert [s.wheels.ticks for s in s1] != [s.wheels.ticks for s in s3]


def test_stop_halts_a_base_on_its_route() -> None:
    ctx = make()
    base = registry.create("base", ctx.config.base, ctx)
    ctx.clock.sleep(10.0)
    moving = base.read()
    assert math.hypot(moving.odometry.vx, moving.odometry.vy) > 0.1
    base.stop()
    ctx.clock.sleep(1.0)  # 0.3 m/s at 1 m/s^2: stopped within 0.3 s
    a = base.read()
    ctx.clock.sleep(5.0)
    b = base.read()
    assert a.ground_truth == b.ground_truth
    assert math.hypot(a.ground_truth.x - moving.ground_truth.x,
                      a.ground_truth.y - moving.ground_truth.y) < 0.1


def test_the_sim_base_runs_the_real_driver_code() -> None:
    # the reading, unwrapping, odometry and command paths are WheelBase's own methods: the
    # sim overrides only the hardware hooks
    _check_runs_driver_code(
        SimBase, WheelBase, ("read", "samples", "_process", "set_velocity", "stop",
                             "reset_odometry", "_check_command_timeout", "_watch", "open",
                             "close"),
        {"_read_raw", "_send_rpm", "_open_backend", "_close_backend", "describe"})


class _Replay(WheelBase[WheelBaseConfig]):
    """A wheel base whose 'hardware' replays recorded raw reads."""

    def __init__(self, raws: list[RawWheels], ctx: DeviceContext) -> None:
        super().__init__(WheelBaseConfig(), ctx)
        self._raws = iter(raws)

    def _read_raw(self) -> RawWheels:
        return next(self._raws)


def test_the_sim_ticks_through_a_hardware_driver_give_the_same_odometry(
        monkeypatch: pytest.MonkeyPatch) -> None:
    ctx = make("base:\n  plugin: sim\n  params: {odom_start: zero}\n", wheel_slip=0.02,
               encoder_noise_ticks=2.0)
    base = registry.create("base", ctx.config.base, ctx)
    raws: list[RawWheels] = []
    real_read_raw = base._read_raw

    def spy() -> RawWheels:
        raws.append(real_read_raw())
        return raws[-1]

    monkeypatch.setattr(base, "_read_raw", spy)
    rate = Rate(ctx.clock, 25.0)
    samples = []
    for _ in range(500):  # 20 s of the route, int32 wraps and all
        samples.append(base.read())
        rate.sleep()
    replay = _Replay(raws, DeviceContext(ctx.config, ctx.clock))
    again = [replay.read() for _ in raws]
    assert [s.odometry for s in again] == [s.odometry for s in samples]
    assert [s.wheels for s in again] == [s.wheels for s in samples]
    assert samples[-1].odometry.x != 0.0


def test_the_driver_command_timeout_stops_the_sim_base(monkeypatch: pytest.MonkeyPatch) -> None:
    ctx = make(route="none")
    base = registry.create("base", PluginSpec("sim", {"command_timeout_s": 0.3}), ctx)
    base.set_velocity(0.2, 0.0, 0.0)
    ctx.clock.sleep(0.2)
    assert base.read().odometry.vx > 0.1 and base.stats.command_timeouts == 0
    ctx.clock.sleep(0.2)  # 0.4 s since the command: the driver's check before the read
    base.read()
    assert base.stats.command_timeouts == 1
    # the set-point went out as wheel rpm, like to a real controller (hand-worked: 1039 rpm)
    sent: list[tuple[int, int, int, int]] = []
    monkeypatch.setattr(base, "_send_rpm", sent.append)
    base.set_velocity(0.2, 0.0, 0.0)
    assert sent == [(-1039, 1039, -1039, 1039)]


def test_on_a_real_clock_the_driver_watchdog_stops_the_sim_base(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """No read after the command: only WheelBase's watchdog thread can stop the wheels (the
    world's own controller timeout is set far beyond, so it is not the one that acts)."""
    cfg = loads_config("sim: {route: none}\n")
    ctx = DeviceContext(cfg, MonotonicClock())
    base = registry.create("base", PluginSpec("sim", {"command_timeout_s": 0.2}), ctx)
    base.world.base.command_timeout_ns = s_to_ns(3600.0)
    sent: list[tuple[int, int, int, int]] = []
    real_send = base._send_rpm

    def spy(rpm: tuple[int, int, int, int]) -> None:
        sent.append(rpm)
        real_send(rpm)

    monkeypatch.setattr(base, "_send_rpm", spy)
    with base:
        assert base._watchdog is not None and base._watchdog.is_alive()
        base.set_velocity(0.2, 0.0, 0.0)
        assert wait_until(lambda: base.stats.command_timeouts == 1, 3.0)
        assert sent == [(-1039, 1039, -1039, 1039), (0, 0, 0, 0)]
        assert base.world.base._cmd == (0.0, 0.0, 0.0)
    assert base._watchdog is None
