"""The TMCL bases (``tmcl_serial``, ``tmcl_can``) on fake TMCL modules (pty, virtual CAN).

The real transports, axis group and wheel-base framework run on top of fakes that speak the
protocol; the tests look at the frames the modules received.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import uuid
from collections.abc import Iterator

import pytest

from tests.fakes.tmcl_module import (
    CanTmclServer,
    FakeTmclBus,
    PtyTmclServer,
    ScriptedBaseMotion,
    assert_pose_close,
    youbot_base_modules,
)
from youbotloc.clock import VirtualClock
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.tmcl import Command
from youbotloc.drivers.tmcl_base import TmclSerialBase
from youbotloc.errors import ConfigError, DeviceStatusError, DeviceTimeoutError, SafetyError
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot import mecanum

SCRIPT = [(1.0, 0.3, 0.0, 0.0), (1.0, 0.0, 0.0, 0.6), (1.0, 0.1, -0.2, 0.3), (0.5, 0.0, 0.0, 0.0)]

# Motor rpm set-points worked by hand (reference §1.3, §2.3; r = 0.0475, gear 364/9405):
# rpm = w * 60 / (2 pi * 364/9405) = w * 246.7339.
# vx = 0.2: w = +-0.2/0.0475 = +-80/19 rad/s -> +-1038.88 -> +-1039 (LF, LB backwards)
VX_0_2_RPM = [-1039, 1039, -1039, 1039]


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


def test_serial_odometry_follows_scripted_motion(vclock: VirtualClock) -> None:
    motion = ScriptedBaseMotion(SCRIPT, t0=5.0)
    for base, _ in _serial_base(vclock, motion, rate_hz=100.0):
        samples = list(base.samples(count=360))
        true = motion.true_pose(vclock.now_ns() / 1e9)
        assert_pose_close(samples[-1].odometry, true)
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
        # the transport of the driver's axis group, and its facts in describe()
        assert base.transport is base.axes.transport
        # the driver's stats and its bus's both stand: neither overwrites the other
        d = base.describe()
        assert d["link"]["port"] == base.transport.describe()["port"]
        assert d["link"]["stats"]["requests"] > 0 and "requests" not in d["stats"]
        assert d["stats"] == dataclasses.asdict(base.stats)


def test_can_odometry_follows_scripted_motion(vclock: VirtualClock) -> None:
    motion = ScriptedBaseMotion(SCRIPT[:2], t0=5.0)
    bus = youbot_base_modules(motion, time_fn=lambda: vclock.now_ns() / 1e9)
    ch = f"base-{uuid.uuid4().hex[:8]}"
    with CanTmclServer(bus, ch):
        p = {"transport": {"interface": "virtual", "channel": ch}}
        with create("base", PluginSpec("tmcl_can", p), DeviceContext(clock=vclock)) as base:
            last = list(base.samples(count=220))[-1]
    assert_pose_close(last.odometry, motion.true_pose(vclock.now_ns() / 1e9))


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
        assert_pose_close(samples[-1].odometry, motion.true_pose(samples[-1].t_ns / 1e9))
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
    cfg = loads_config("base:\n  plugin: tmcl_can\n  params:\n    geometry:\n"
                       "      wheel_radius_m: 0.05\n      gear_ratio: 0.04\n", "r.yaml")
    base = create("base", cfg.base, DeviceContext(cfg))
    assert base.geo.wheel_radius_m == 0.05 and base.geo.ticks_per_round == 4000
