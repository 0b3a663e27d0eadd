"""The EtherCAT base (``ethercat``) on the fake pysoem master: odometry, commands, the
command watchdog on real clocks, and slave checks."""

from __future__ import annotations

import time

import pytest

from tests.fakes.soem_master import FakeMotor, FakeSoemNetwork
from tests.fakes.stepped_clock import SteppedRealtimeClock
from tests.fakes.tmcl_module import ScriptedBaseMotion, assert_pose_close
from tests.fakes.waiting import wait_until
from youbotloc.clock import MonotonicClock
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.ethercat_base import EthercatBase
from youbotloc.errors import ConfigError, DeviceIOError
from youbotloc.registry import DeviceContext, create

# Motor rpm set-points worked by hand (reference §1.3, §2.3; r = 0.0475, L + W = 0.77,
# gear 364/9405): rpm = w * 60 / (2 pi * 364/9405) = w * 246.7339.
# vx = 0.2: w = +-0.2/0.0475 = +-80/19 rad/s -> +-1038.88 -> +-1039 (LF, LB backwards)
VX_0_2_RPM = [-1039, 1039, -1039, 1039]
# wz = 0.5: w = 0.77 / (2 * 0.0475) * 0.5 = 77/19 rad/s on every wheel -> 999.92 -> 1000
WZ_0_5_RPM = [1000, 1000, 1000, 1000]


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
        assert_pose_close(last.odometry, true, tol=5e-3)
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


def test_bad_params_are_config_errors() -> None:
    cfg = loads_config("base:\n  plugin: ethercat\n  params:\n    transport: {iface: x}\n",
                       "r.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        create("base", cfg.base, DeviceContext(cfg))
