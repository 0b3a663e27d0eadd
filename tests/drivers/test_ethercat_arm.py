"""The EtherCAT arm (``ethercat``) on the fake pysoem master, alone and beside the EtherCAT
base on one shared bus."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.fakes.soem_master import FakeMotor, FakeSoemNetwork
from youbotloc.arm_pose import motion
from youbotloc.clock import MonotonicClock
from youbotloc.config import DEFAULT_POSES, PluginSpec, loads_config
from youbotloc.config.arm import ArmSafetyConfig
from youbotloc.drivers.ethercat import ControllerMode, EthercatMaster
from youbotloc.drivers.ethercat_arm import EthercatArm
from youbotloc.drivers.ethercat_base import EthercatBase
from youbotloc.errors import ConfigError, DeviceIOError, DeviceStatusError, SafetyError
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot.limits import GEAR_RATIOS, INVERTED
from youbotloc.youbot.motors import rad_to_ticks

VIEW = DEFAULT_POSES["viewing"]
SAFETY = ArmSafetyConfig(max_speed_rad_s=0.5, tolerance_rad=0.01, move_timeout_s=5.0)


@pytest.fixture
def arm_net(monkeypatch: pytest.MonkeyPatch) -> FakeSoemNetwork:
    """The youBot bus: 4 base controllers, then the 5 arm joints at positions 5..9."""
    motors = [FakeMotor(name=n) for n in ("TMCM-1632", "TMCM-174", "TMCM-1632", "TMCM-174")]
    for j in range(5):
        m = FakeMotor(name="TMCM-1610")
        m.position = float(rad_to_ticks(VIEW[j], GEAR_RATIOS[j], INVERTED[j]))
        m.target_position = int(m.position)
        m.error_flags = 0x8000  # INITIALIZED
        motors.append(m)
    net = FakeSoemNetwork(motors)
    monkeypatch.setattr(EthercatArm, "pysoem_module", net.module)
    monkeypatch.setattr(EthercatArm, "check_permissions", False)
    return net


def _master(arm: EthercatArm) -> EthercatMaster:
    """The open arm's master (``None`` only while the arm is closed)."""
    assert arm.master is not None
    return arm.master


def _ecat_arm(params: dict[str, object] | None = None) -> EthercatArm:
    p = {"transport": {"interface": "eth3", "cycle_hz": 500.0}, **(params or {})}
    return create("arm", PluginSpec("ethercat", p), DeviceContext(clock=MonotonicClock()))


def test_ethercat_arm_reads_holds_and_moves(arm_net: FakeSoemNetwork) -> None:
    with _ecat_arm() as arm:
        s = arm.read()
        assert s.calibrated and np.allclose(s.position_rad, VIEW, atol=1e-4)
        _master(arm).wait_cycle(1.0)
        _master(arm).wait_cycle(1.0)
        # on open every joint holds where it is (position control at its own reading)
        for m in arm_net.motors[4:]:
            assert m.outputs_seen[-1] == (int(m.position), ControllerMode.POSITION_CONTROL)
        assert all(m.outputs_seen == [] or m.outputs_seen[-1][1] == 0 for m in arm_net.motors[:4])
        target = (VIEW[0] + 0.05, VIEW[1], VIEW[2] - 0.05, VIEW[3], VIEW[4] + 0.05)
        fast = ArmSafetyConfig(max_speed_rad_s=2.0, max_accel_rad_s2=10.0, tolerance_rad=0.005)
        result = motion.move_to(arm, target, fast, arm.clock)
        assert result.max_residual_rad <= 0.005


def test_ethercat_out_of_limit_target_sends_no_set_point(arm_net: FakeSoemNetwork) -> None:
    with _ecat_arm() as arm:
        _master(arm).wait_cycle(1.0)
        _master(arm).wait_cycle(1.0)
        holds = [m.outputs_seen[-1] for m in arm_net.motors[4:]]
        for m in arm_net.motors[4:]:
            m.outputs_seen.clear()
        with pytest.raises(SafetyError, match="arm_joint_1"):
            motion.move_to(arm, (6.0, *VIEW[1:]), SAFETY, arm.clock)
        _master(arm).wait_cycle(1.0)
        _master(arm).wait_cycle(1.0)
        for m, hold in zip(arm_net.motors[4:], holds):
            assert m.outputs_seen and set(m.outputs_seen) == {hold}  # only the hold image


def test_ethercat_error_flags_and_uncalibrated(arm_net: FakeSoemNetwork) -> None:
    arm_net.motors[6].error_flags = 0  # joint 3 not INITIALIZED
    with _ecat_arm() as arm:
        assert not arm.read().calibrated
        with pytest.raises(SafetyError, match="not calibrated"):
            motion.move_to(arm, VIEW, SAFETY, arm.clock)
    with _ecat_arm({"calibration_check": "assume"}) as arm:
        assert arm.read().calibrated
        arm_net.motors[8].error_flags = 0x8000 | 0x8  # over-temperature on joint 5
        _master(arm).wait_cycle(1.0)
        _master(arm).wait_cycle(1.0)
        with pytest.raises(DeviceStatusError, match="arm_joint_5: OVER_TEMPERATURE"):
            motion.move_to(arm, VIEW, SAFETY, arm.clock)


def test_ethercat_encoder_outside_its_range_is_uncalibrated(arm_net: FakeSoemNetwork) -> None:
    # an encoder zeroed at power-on away from the stops, then moved the other way
    arm_net.motors[4].position = 20000.0
    with _ecat_arm() as arm:
        assert not arm.read().calibrated
    arm_net.motors[4].position = 0.0  # at the calibration stop: accepted
    with _ecat_arm() as arm:
        assert arm.read().calibrated


def test_ethercat_wrong_slave_is_refused(arm_net: FakeSoemNetwork) -> None:
    arm_net.motors[5].name = "TMCM-1632"
    with pytest.raises(DeviceIOError, match="slave 6 on eth3 is 'TMCM-1632'"):
        _ecat_arm().open()
    time.sleep(0)  # nothing left running


YOUBOT_ETHERCAT = """\
base:
  plugin: ethercat
  params:
    transport: {interface: eth3, cycle_hz: 500.0}
arm:
  plugin: ethercat
  params:
    transport: {interface: eth3, cycle_hz: 500.0}
"""


def _settle(master: EthercatMaster) -> None:
    for _ in range(3):
        assert master.wait_cycle(1.0)


def test_base_and_arm_share_one_master_on_one_bus(arm_net: FakeSoemNetwork,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(EthercatBase, "pysoem_module", arm_net.module)
    monkeypatch.setattr(EthercatBase, "check_permissions", False)
    cfg = loads_config(YOUBOT_ETHERCAT, "youbot.yaml")
    ctx = DeviceContext(cfg, MonotonicClock())
    base = create("base", cfg.base, ctx)
    arm = create("arm", cfg.arm, ctx)
    assert isinstance(base, EthercatBase) and isinstance(arm, EthercatArm)
    base.open()
    arm.open()
    try:
        master = base.master
        assert master is not None and arm.master is master
        assert ctx.peek("ethercat:eth3") is master
        assert len(arm_net.masters) == 1  # one pysoem.Master ...
        soem = arm_net.masters[0]
        assert soem.open.call_count == 1 and soem.open.call_args.args[0] == "eth3"  # opened once
        assert len(master.slaves) == 9
        # both plugins drive their own slaves through the one cycle
        base.set_velocity(0.0, 0.0, 0.5)
        _settle(master)
        wheels = [m.outputs_seen[-1] for m in arm_net.motors[:4]]
        assert all(mode == ControllerMode.VELOCITY_CONTROL and v != 0 for v, mode in wheels)
        holds = [m.outputs_seen[-1] for m in arm_net.motors[4:]]
        assert all(mode == ControllerMode.POSITION_CONTROL for _, mode in holds)
        s = arm.read()
        assert s.calibrated and np.allclose(s.position_rad, VIEW, atol=1e-4)
        assert base.read().wheels.error_flags == (0, 0, 0, 0)

        # the arm leaves: the bus keeps running for the base, the joints keep holding
        arm.close()
        assert arm.master is None and master.is_open
        base.set_velocity(0.1, 0.0, 0.0)
        _settle(master)
        assert [m.outputs_seen[-1] for m in arm_net.motors[4:]] == holds
        assert all(m.outputs_seen[-1][1] == ControllerMode.VELOCITY_CONTROL
                   for m in arm_net.motors[:4])
        assert [m.outputs_seen[-1] for m in arm_net.motors[:4]] != wheels
        base.read()
        # it comes back onto the same master
        arm.open()
        assert arm.master is master and len(arm_net.masters) == 1
        assert arm.read().calibrated

        # the base leaves: the arm still works (and still moves)
        base.close()
        assert master.is_open and soem.close.call_count == 0
        assert [m.outputs_seen[-1] for m in arm_net.motors[:4]] == [(0, 2)] * 4  # final stop
        target = (VIEW[0] + 0.05, *VIEW[1:])
        fast = ArmSafetyConfig(max_speed_rad_s=2.0, max_accel_rad_s2=10.0, tolerance_rad=0.005)
        assert motion.move_to(arm, target, fast, arm.clock).max_residual_rad <= 0.005
    finally:
        arm.close()
        base.close()
    # both gone: the one master is closed, once
    assert not master.is_open
    assert soem.close.call_count == 1 and len(arm_net.masters) == 1
    with pytest.raises(DeviceIOError, match="not open"):
        master.read_inputs([5])


def test_reopened_shared_master_sends_no_stale_set_point(arm_net: FakeSoemNetwork) -> None:
    ctx = DeviceContext(clock=MonotonicClock())
    spec = PluginSpec("ethercat", {"transport": {"interface": "eth3", "cycle_hz": 500.0}})
    arm = create("arm", spec, ctx)
    with arm:
        target = (VIEW[0] + 0.05, *VIEW[1:])
        fast = ArmSafetyConfig(max_speed_rad_s=2.0, max_accel_rad_s2=10.0, tolerance_rad=0.005)
        motion.move_to(arm, target, fast, arm.clock)
        first = arm.master
    # someone moves joint 1 back while we are away; the last set-point must not come back
    back = float(rad_to_ticks(VIEW[0], GEAR_RATIOS[0], INVERTED[0]))
    arm_net.motors[4].position = back
    with arm:
        assert arm.master is first and len(arm_net.masters) == 2
        assert arm.read().position_rad[0] == pytest.approx(VIEW[0], abs=1e-4)
        assert arm_net.motors[4].position == back


@pytest.mark.parametrize(("params", "match"), [
    ("slavs: [5, 6, 7, 8, 9]", r":4: arm.params.slavs: unknown key"),
    ("slaves: [5, 6, 7]", r"arm.params: slaves: needs 5 values"),
])
def test_bad_params_are_config_errors(params: str, match: str) -> None:
    cfg = loads_config(f"arm:\n  plugin: ethercat\n  params:\n    {params}\n")
    with pytest.raises(ConfigError, match=match):
        create("arm", cfg.arm, DeviceContext(cfg))
