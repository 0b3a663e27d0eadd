"""Base drivers on fake TMCL modules (pty, virtual CAN) and the fake EtherCAT master."""

from __future__ import annotations

import logging
import math
import time
import uuid
from collections.abc import Iterator

import pytest

from tests.fakes.soem_master import FakeMotor, FakeSoemNetwork
from tests.fakes.stepped_clock import SteppedRealtimeClock
from tests.fakes.tmcl_module import (
    CanTmclServer,
    FakeTmclBus,
    PtyTmclServer,
    ScriptedBaseMotion,
    youbot_base_modules,
)
from tests.fakes.waiting import wait_until
from youbotloc.clock import MonotonicClock, VirtualClock
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.base import EthercatBase, TmclSerialBase
from youbotloc.drivers.tmcl import Command
from youbotloc.errors import (
    ConfigError,
    DeviceIOError,
    DeviceStatusError,
    DeviceTimeoutError,
    SafetyError,
)
from youbotloc.registry import DeviceContext, create
from youbotloc.types import Odometry, Pose2D
from youbotloc.youbot import mecanum

SCRIPT = [(1.0, 0.3, 0.0, 0.0), (1.0, 0.0, 0.0, 0.6), (1.0, 0.1, -0.2, 0.3), (0.5, 0.0, 0.0, 0.0)]

# Motor rpm set-points worked by hand (reference §1.3, §2.3; r = 0.0475, L + W = 0.77,
# gear 364/9405): rpm = w * 60 / (2 pi * 364/9405) = w * 246.7339.
# vx = 0.2: w = +-0.2/0.0475 = +-80/19 rad/s -> +-1038.88 -> +-1039 (LF, LB backwards)
VX_0_2_RPM = [-1039, 1039, -1039, 1039]
# wz = 0.5: w = 0.77 / (2 * 0.0475) * 0.5 = 77/19 rad/s on every wheel -> 999.92 -> 1000
WZ_0_5_RPM = [1000, 1000, 1000, 1000]


@pytest.fixture
def vclock() -> VirtualClock:
    return VirtualClock(5_000_000_000)


def _serial_base(vclock: VirtualClock, motion: ScriptedBaseMotion | None = None, **params: object
                 ) -> Iterator[tuple[TmclSerialBase, FakeTmclBus]]:
    bus = youbot_base_modules(motion, time_fn=lambda: vclock.now_ns() / 1e9)
    with PtyTmclServer(bus) as srv:
        p = {"transport": {"port": srv.port, "baudrate": 115200, "reply_timeout_s": 0.05},
             **params}
        base = create("base", PluginSpec("tmcl_serial", p), DeviceContext(clock=vclock))
        with base:
            yield base, bus


def _assert_pose_close(odo: Odometry, true: Pose2D, tol: float = 3e-3) -> None:
    assert abs(odo.x - true.x) < tol, (odo, true)
    assert abs(odo.y - true.y) < tol, (odo, true)
    assert abs(odo.yaw - true.yaw) < tol, (odo, true)


def test_serial_odometry_follows_scripted_motion(vclock: VirtualClock) -> None:
    motion = ScriptedBaseMotion(SCRIPT, t0=5.0)
    for base, _ in _serial_base(vclock, motion, rate_hz=100.0):
        samples = list(base.samples(count=360))
        true = motion.true_pose(vclock.now_ns() / 1e9)
        _assert_pose_close(samples[-1].odometry, true)
        assert true.yaw == pytest.approx(0.9) and true.x > 0.3
        # twist from the velocities during the first segment
        mid = samples[50]
        assert mid.odometry.vx == pytest.approx(0.3, abs=2e-3)
        assert mid.odometry.wz == pytest.approx(0.0, abs=2e-3)
        # stamps: host clock, strictly increasing, 10 ms apart
        ts = [s.t_ns for s in samples]
        assert all(b > a for a, b in zip(ts, ts[1:]))
        assert samples[1].t_ns - samples[0].t_ns == pytest.approx(10_000_000, abs=1_000_000)
        assert samples[0].clock == "host_mono" and samples[0].odometry.clock == "host_mono"
        assert samples[0].wheels.error_flags == (0, 0, 0, 0)


def test_can_odometry_follows_scripted_motion(vclock: VirtualClock) -> None:
    motion = ScriptedBaseMotion(SCRIPT[:2], t0=5.0)
    bus = youbot_base_modules(motion, time_fn=lambda: vclock.now_ns() / 1e9)
    ch = f"base-{uuid.uuid4().hex[:8]}"
    with CanTmclServer(bus, ch):
        p = {"transport": {"interface": "virtual", "channel": ch}}
        with create("base", PluginSpec("tmcl_can", p), DeviceContext(clock=vclock)) as base:
            last = list(base.samples(count=220))[-1]
    _assert_pose_close(last.odometry, motion.true_pose(vclock.now_ns() / 1e9))


def test_encoder_wrap_around(vclock: VirtualClock) -> None:
    geo = mecanum.DEFAULT_GEOMETRY
    near = (1 << 31) - 20_000
    motion = ScriptedBaseMotion([(2.0, 0.4, 0.0, 0.0)], t0=5.0,
                                initial_ticks=(-near, near, -near, near))
    for base, _ in _serial_base(vclock, motion):
        samples = list(base.samples(count=150))
        ticks = [s.wheels.ticks[1] for s in samples]
        assert max(ticks) > (1 << 31) - 20_000 and min(ticks) < 0  # RF wrapped
        assert base.stats.wraps >= 2
        angles = [s.wheels.angle_rad[1] for s in samples]
        assert all(b >= a for a, b in zip(angles, angles[1:]))  # unwrapped: no jump
        # counted from the first read, not from the counters' arbitrary start near 2**31
        assert samples[0].wheels.angle_rad == (0.0, 0.0, 0.0, 0.0)
        assert abs(angles[-1]) < 100.0
        _assert_pose_close(samples[-1].odometry, motion.true_pose(samples[-1].t_ns / 1e9))
    assert geo.ticks_to_rad(geo.rad_to_ticks(1.0)) == pytest.approx(1.0)


def test_velocity_command_and_timeout(vclock: VirtualClock, caplog: pytest.LogCaptureFixture
                                      ) -> None:
    for base, bus in _serial_base(vclock, None, command_timeout_s=0.2):
        base.set_velocity(0.2, 0.0, 0.0)
        rot = [(r.command, r.value) for m in bus.modules.values() for r in m.requests
               if r.command in (Command.ROR, Command.ROL)]
        expected = VX_0_2_RPM
        assert expected[0] < 0 < expected[1]  # LF turns backwards for +x
        assert rot == [(Command.ROR if v >= 0 else Command.ROL, abs(v)) for v in expected]
        assert [bus[a].axes[0].velocity_rpm for a in (1, 2, 3, 4)] == expected
        vclock.advance(100_000_000)
        s = base.read()
        assert s.odometry.vx == pytest.approx(0.2, abs=2e-3)
        with caplog.at_level(logging.WARNING):
            vclock.advance(300_000_000)
            base.read()
        assert "stopping the wheels" in caplog.text
        assert base.stats.command_timeouts == 1
        assert all(any(r.command == Command.MST for r in m.requests)
                   for m in bus.modules.values())
        vclock.advance(100_000_000)
        assert base.read().odometry.vx == pytest.approx(0.0, abs=1e-9)
        with pytest.raises(SafetyError, match="max_linear_m_s"):
            base.set_velocity(2.0, 0.0, 0.0)
        with pytest.raises(SafetyError, match="finite"):
            base.set_velocity(math.nan, 0.0, 0.0)


def test_motor_fault_flags_surface_and_stop(vclock: VirtualClock,
                                            caplog: pytest.LogCaptureFixture) -> None:
    for base, bus in _serial_base(vclock, None, error_flags_param=200):
        base.set_velocity(0.1, 0.0, 0.0)
        bus[2].axes[0].params[200] = 0x1 | 0x8000  # OVER_CURRENT on RF
        with caplog.at_level(logging.WARNING):
            s = base.read()
        assert s.wheels.error_flags[1] == 0x8001
        assert base.faults["RF"] == ["OVER_CURRENT"] and base.faults["LF"] == []
        assert "wheel RF: motor controller fault OVER_CURRENT" in caplog.text
        assert any(r.command == Command.MST for r in bus[1].requests)  # stopped on fault
    for base, bus in _serial_base(vclock, None, error_flags_param=200, fail_on_fault=True):
        bus[4].axes[0].params[200] = 0x20000
        with pytest.raises(DeviceStatusError, match="RB: I2T_EXCEEDED"):
            base.read()


def test_read_timeout_is_clear_and_does_not_hang(vclock: VirtualClock) -> None:
    for base, bus in _serial_base(vclock, None):
        bus[3].faults.silent = 10
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="module 3"):
            base.read()
        assert time.monotonic() - t0 < 2.0
        bus[3].faults.silent = 0
        base.read()


def test_bad_params_are_config_errors() -> None:
    cfg = loads_config("base:\n  plugin: tmcl_serial\n  params:\n    rate_hz: 0\n", "robot.yaml")
    with pytest.raises(ConfigError, match=r"robot.yaml:4: base.params.rate_hz: must be >= 1"):
        create("base", cfg.base, DeviceContext(cfg))
    cfg = loads_config("base:\n  plugin: ethercat\n  params:\n    transport: {iface: x}\n",
                       "r.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        create("base", cfg.base, DeviceContext(cfg))
    cfg = loads_config("base:\n  plugin: tmcl_can\n  params:\n    geometry:\n"
                       "      wheel_radius_m: 0.05\n      gear_ratio: 0.04\n", "r.yaml")
    base = create("base", cfg.base, DeviceContext(cfg))
    assert base.geo.wheel_radius_m == 0.05 and base.geo.ticks_per_round == 4000


@pytest.fixture
def ethercat_net(monkeypatch: pytest.MonkeyPatch) -> FakeSoemNetwork:
    net = FakeSoemNetwork.youbot_base()
    monkeypatch.setattr(EthercatBase, "pysoem_module", net.module)
    monkeypatch.setattr(EthercatBase, "check_permissions", False)
    return net


def _ecat(params: dict[str, object] | None = None) -> EthercatBase:
    p = {"transport": {"interface": "eth3", "cycle_hz": 500.0}, **(params or {})}
    return create("base", PluginSpec("ethercat", p), DeviceContext(clock=MonotonicClock()))


def test_ethercat_base_odometry_and_commands(ethercat_net: FakeSoemNetwork) -> None:
    motion = ScriptedBaseMotion([(0.3, 0.2, 0.1, 0.4)])
    with _ecat() as base:
        base.read()  # odometry starts here; the wheels start moving after it
        motion.t0 = time.monotonic() + 0.02
        ethercat_net.motion = lambda pos, t: motion.wheel(pos - 1, t)
        samples = list(base.samples(count=50, rate_hz=100.0))
        assert base.master is not None and base.master.wait_cycle(1.0)
        last = base.read()
        true = motion.true_pose(last.t_ns / 1e9)
        assert samples[0].t_ns <= samples[-1].t_ns <= last.t_ns
        _assert_pose_close(last.odometry, true, tol=5e-3)
        ethercat_net.motion = None
        base.set_velocity(0.0, 0.0, 0.5)
        assert base.master is not None and base.master.wait_cycle(1.0)
        base.master.wait_cycle(1.0)
        expected = WZ_0_5_RPM
        assert [m.outputs_seen[-1] for m in ethercat_net.motors] == [(v, 2) for v in expected]
        ethercat_net.motors[0].error_flags = 0x10000
        base.master.wait_cycle(1.0)
        base.master.wait_cycle(1.0)
        s = base.read()
        assert s.wheels.error_flags[0] == 0x10000 and base.faults["LF"] == ["TIMEOUT"]
    assert [m.outputs_seen[-1] for m in ethercat_net.motors] == [(0, 2)] * 4


def _ecat_on(clock: SteppedRealtimeClock, **params: object) -> EthercatBase:
    p = {"transport": {"interface": "eth3", "cycle_hz": 500.0}, **params}
    return create("base", PluginSpec("ethercat", p), DeviceContext(clock=clock))


def _wheels_at(net: FakeSoemNetwork, rpm: list[int]) -> bool:
    return [m.outputs_seen[-1][0] for m in net.motors] == rpm


def test_watchdog_thread_stops_a_stale_command(ethercat_net: FakeSoemNetwork) -> None:
    """No read after the command: only the watchdog thread can stop the wheels."""
    clock = SteppedRealtimeClock()
    expected = VX_0_2_RPM
    with _ecat_on(clock, command_timeout_s=0.2) as base:
        assert base._watchdog is not None and base._watchdog.is_alive()
        t0 = time.monotonic()
        base.set_velocity(0.2, 0.0, 0.0)
        assert wait_until(lambda: _wheels_at(ethercat_net, expected))
        assert wait_until(lambda: base.stats.command_timeouts == 1)
        assert time.monotonic() - t0 >= 0.2  # not before the timeout
        assert wait_until(lambda: _wheels_at(ethercat_net, [0, 0, 0, 0]))
    assert base._watchdog is None


def test_watchdog_survives_a_wall_clock_step_back(ethercat_net: FakeSoemNetwork) -> None:
    """NTP steps the realtime context clock back an hour right after a command: the
    wheels still stop within command_timeout_s (monotonic), not an hour later."""
    clock = SteppedRealtimeClock()
    with _ecat_on(clock, command_timeout_s=0.2) as base:
        base.set_velocity(0.0, 0.0, 0.5)
        clock.step(-3600 * 1_000_000_000)
        assert wait_until(lambda: base.stats.command_timeouts == 1, 3.0)
        assert wait_until(lambda: _wheels_at(ethercat_net, [0, 0, 0, 0]))
        # and a step forward does not stop a fresh command early
        base.set_velocity(0.0, 0.0, 0.5)
        clock.step(7200 * 1_000_000_000)
        base.read()  # checks the timeout too: 7200 s on the context clock, ~0 s really
        assert base.stats.command_timeouts == 1
        # the master kept cycling through both steps
        assert base.master is not None and base.master.wait_cycle(1.0)


def test_ethercat_base_missing_slave(ethercat_net: FakeSoemNetwork) -> None:
    ethercat_net.motors = ethercat_net.motors[:3]
    ethercat_net.motors.append(FakeMotor(name="TMCM-KR-841"))
    with pytest.raises(DeviceIOError, match="slave 4 on eth3 is 'TMCM-KR-841'"):
        _ecat().open()
    with pytest.raises(DeviceIOError, match="slave 5 missing"):
        _ecat({"slaves": [1, 2, 3, 5], "slave_names": []}).open()


@pytest.mark.hardware
def test_real_base_reads() -> None:
    """Opt-in: YOUBOTLOC_HARDWARE=1 YOUBOTLOC_BASE_PLUGIN=tmcl_serial|tmcl_can|ethercat and
    YOUBOTLOC_BASE_DEVICE=/dev/ttyUSB0 | can0 | eth0. Reads only; nothing moves."""
    import os
    if os.environ.get("YOUBOTLOC_HARDWARE") != "1":
        pytest.skip("real hardware: set YOUBOTLOC_HARDWARE=1 and YOUBOTLOC_BASE_DEVICE")
    plugin = os.environ.get("YOUBOTLOC_BASE_PLUGIN", "tmcl_serial")
    dev = os.environ["YOUBOTLOC_BASE_DEVICE"]
    key = {"tmcl_serial": "port", "tmcl_can": "channel", "ethercat": "interface"}[plugin]
    base = create("base", PluginSpec(plugin, {"transport": {key: dev}}),
                  DeviceContext(clock=MonotonicClock()))
    with base:
        samples = list(base.samples(count=20))
    assert all(b.t_ns > a.t_ns for a, b in zip(samples, samples[1:]))
