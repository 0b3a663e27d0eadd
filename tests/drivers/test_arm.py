"""Arm drivers on fake TMCL arm modules (pty, virtual CAN) and the fake EtherCAT master.

The real transports, the real driver and the real safe-motion code run on top of fakes that
speak the protocol; the tests look at the frames the modules received.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import pytest

from tests.fakes.arm_modules import STATUS_PARAM, ArmModuleSet, youbot_arm_modules
from tests.fakes.soem_master import FakeMotor, FakeSoemNetwork
from tests.fakes.tmcl_module import CanTmclServer, PtyTmclServer
from youbotloc.arm_pose import motion
from youbotloc.clock import MonotonicClock, VirtualClock
from youbotloc.config import DEFAULT_POSES, PluginSpec, loads_config
from youbotloc.config.arm import ArmSafetyConfig
from youbotloc.drivers.arm import EthercatArm, TmclArm, TmclSerialArm
from youbotloc.drivers.base import EthercatBase
from youbotloc.drivers.ethercat import ControllerMode, EthercatMaster
from youbotloc.drivers.tmcl import AxisParam, Command
from youbotloc.errors import (
    ConfigError,
    DeviceIOError,
    DeviceStatusError,
    DeviceTimeoutError,
    SafetyError,
)
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD, GEAR_RATIOS, INVERTED
from youbotloc.youbot.motors import rad_to_ticks

VIEW = DEFAULT_POSES["viewing"]
#: a short move near the viewing pose (keeps the pty round trips few)
NEAR = (VIEW[0] + 0.15, VIEW[1] - 0.1, VIEW[2] + 0.12, VIEW[3] - 0.08, VIEW[4] + 0.2)
SAFETY = ArmSafetyConfig(max_speed_rad_s=0.5, tolerance_rad=0.01, move_timeout_s=5.0)


@pytest.fixture
def vclock() -> VirtualClock:
    return VirtualClock(7_000_000_000)


@contextmanager
def _serial_arm(vclock: VirtualClock, mods: ArmModuleSet, **params: object
                ) -> Iterator[TmclArm]:
    with PtyTmclServer(mods.bus) as srv:
        p = {"transport": {"port": srv.port, "baudrate": 115200, "reply_timeout_s": 0.05},
             **params}
        arm = create("arm", PluginSpec("tmcl_serial", p), DeviceContext(clock=vclock))
        with arm:
            yield arm


def _mods(vclock: VirtualClock, start: tuple[float, ...] = VIEW, *, layout: str = "modules",
          first_address: int = 1, calibrated: bool = True) -> ArmModuleSet:
    return youbot_arm_modules(start, time_fn=lambda: vclock.now_ns() / 1e9, layout=layout,
                              first_address=first_address, calibrated=calibrated)


def test_serial_read_converts_ticks_with_gear_inversion_and_offset(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    offsets = [0.0, 0.0, 0.1, 0.0, 0.0]
    with _serial_arm(vclock, mods, offsets_rad=offsets) as arm:
        s = arm.read()
        assert s.calibrated and s.clock == vclock.name and s.t_ns == vclock.now_ns()
        for j in range(5):
            resolution = GEAR_RATIOS[j] * 2 * math.pi / 4000
            assert abs(s.position_rad[j] - (VIEW[j] + offsets[j])) <= resolution
        # inverted joints read negative ticks for positive angles
        assert mods.joint_ticks(0) < 0 and mods.joint_ticks(2) < 0
        # speed cap set at open: 1.2 * 0.5 rad/s at the joint, in motor rpm
        expected = round(0.6 / (GEAR_RATIOS[0] * 2 * math.pi) * 60)
        assert mods.axis(0).params[AxisParam.MAX_POSITIONING_VELOCITY] == expected
        expected_limits = np.array(DRIVER_LIMITS_RAD) + np.array(offsets)[:, None]
        assert np.allclose(arm.limits(), expected_limits)


def test_serial_move_reaches_target_through_real_frames(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    with _serial_arm(vclock, mods) as arm:
        result = motion.move_to(arm, NEAR, SAFETY, vclock)
        assert result.reached and result.max_residual_rad <= 0.01
        for j in range(5):
            target = rad_to_ticks(NEAR[j], GEAR_RATIOS[j], INVERTED[j])
            tol_ticks = abs(rad_to_ticks(0.01, GEAR_RATIOS[j], False))
            assert abs(mods.joint_ticks(j) - target) <= tol_ticks
            assert mods.axis(j).target == target  # the last set-point is the target
        mvps = [r for r in mods.module(0).requests if r.command == Command.MVP]
        assert len(mvps) == result.frames_sent and mvps[0].type == 0  # MVP ABS


def test_out_of_limit_target_sends_no_motion_frame(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    with _serial_arm(vclock, mods) as arm:
        bad = (VIEW[0], VIEW[1], VIEW[2], 3.6, VIEW[4])  # beyond joint 4's 3.4292 rad
        with pytest.raises(SafetyError, match="arm_joint_4.*upper limit 3.4292"):
            motion.move_to(arm, bad, SAFETY, vclock)
        assert mods.mvp_count() == 0
        # the driver's own last check refuses a raw set-point too, for every joint at once
        with pytest.raises(SafetyError, match=r"arm_joint_4: set-point 3.6000 rad .* outside "
                                              r"the tick limits \[-155000, -1000\]"):
            arm.command_positions(bad)
        assert mods.mvp_count() == 0


def test_uncalibrated_arm_reads_but_never_moves(vclock: VirtualClock) -> None:
    mods = _mods(vclock, calibrated=False)
    with _serial_arm(vclock, mods) as arm:
        assert not arm.read().calibrated
        with pytest.raises(SafetyError, match="not calibrated"):
            motion.move_to(arm, NEAR, SAFETY, vclock)
        with pytest.raises(SafetyError, match="not calibrated"):
            arm.command_positions(VIEW)
        assert mods.mvp_count() == 0
        mods.set_calibrated(True)
        assert arm.is_calibrated() and arm.read().calibrated


def test_error_flags_during_move_stop_the_arm(vclock: VirtualClock,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    mods = _mods(vclock)
    with _serial_arm(vclock, mods, error_flags_param=STATUS_PARAM) as arm:
        assert arm.read().error_flags == (0,) * 5
        mods.set_flags(3, 0x4000 | 0x8000)  # status bits only: fine
        calls = {"n": 0}
        real = arm.command_positions

        def command(q: Sequence[float]) -> None:
            calls["n"] += 1
            if calls["n"] == 5:
                mods.set_flags(1, 0x20000)  # I2T_EXCEEDED on joint 2
            real(q)

        monkeypatch.setattr(arm, "command_positions", command)
        with pytest.raises(DeviceStatusError, match="arm_joint_2: I2T_EXCEEDED"):
            motion.move_to(arm, NEAR, SAFETY, vclock)
        # stop = hold: the last MVP of each joint is its position at the stop
        last = [r for r in mods.module(1).requests if r.command == Command.MVP][-1]
        assert abs(last.value - mods.joint_ticks(1)) <= 1


def test_stalled_joint_times_out(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    mods.stall(2)
    with _serial_arm(vclock, mods) as arm:
        safety = ArmSafetyConfig(max_tracking_error_rad=0.0, move_timeout_s=2.0)
        with pytest.raises(DeviceTimeoutError, match=r"arm_joint_3 off by 0\.12"):
            motion.move_to(arm, NEAR, safety, vclock)


def test_ctrl_c_during_serial_move_holds_every_joint(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    with _serial_arm(vclock, mods) as arm:
        def progress(fraction: float, state: object) -> None:
            if fraction > 0.3:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            motion.move_to(arm, NEAR, SAFETY, vclock, progress=progress)
        for j in range(5):  # the stop's MVP ABS is each joint's reading at the stop
            assert abs(mods.axis(j).target - mods.joint_ticks(j)) <= 1
        q = arm.read().position_rad
        assert not np.allclose(q, NEAR, atol=0.01) and not np.allclose(q, VIEW, atol=0.01)


def test_module_that_stops_answering_is_a_clear_error(vclock: VirtualClock) -> None:
    mods = _mods(vclock)
    with _serial_arm(vclock, mods) as arm:
        mods.module(4).faults.silent = 10
        with pytest.raises(DeviceTimeoutError, match="no TMCL reply from module 5"):
            arm.read()


def test_can_arm_on_one_five_axis_module(vclock: VirtualClock) -> None:
    mods = _mods(vclock, layout="axes", first_address=3)
    ch = f"arm-{uuid.uuid4().hex[:8]}"
    with CanTmclServer(mods.bus, ch, module_ids={3: 0x13}):
        p = {"transport": {"interface": "virtual", "channel": ch, "module_ids": {"3": 0x13}},
             "modules": [3] * 5, "motors": [0, 1, 2, 3, 4]}
        with create("arm", PluginSpec("tmcl_can", p), DeviceContext(clock=vclock)) as arm:
            assert np.allclose(arm.read().position_rad, VIEW, atol=1e-4)
            result = motion.move_to(arm, NEAR, SAFETY, vclock)
            assert result.max_residual_rad <= 0.01
            assert len(mods.bus.modules) == 1


def test_bad_params_are_config_errors() -> None:
    cfg = loads_config("arm:\n  plugin: tmcl_serial\n  params:\n    modules: [1, 2, 3]\n")
    with pytest.raises(ConfigError, match=r"arm.params: modules: needs 5 values"):
        create("arm", cfg.arm, DeviceContext(cfg))
    cfg = loads_config("arm:\n  plugin: tmcl_serial\n  params:\n    gear_ratios: [1, 1, 0, 1, 1]\n")
    with pytest.raises(ConfigError, match=r"gear_ratios\[2\]"):
        create("arm", cfg.arm, DeviceContext(cfg))
    cfg = loads_config("arm:\n  plugin: ethercat\n  params:\n    slavs: [5, 6, 7, 8, 9]\n")
    with pytest.raises(ConfigError, match=r":4: arm.params.slavs: unknown key"):
        create("arm", cfg.arm, DeviceContext(cfg))


def test_not_open_is_an_error(vclock: VirtualClock) -> None:
    arm = TmclSerialArm(TmclSerialArm.Config(), DeviceContext(clock=vclock))
    with pytest.raises(DeviceIOError, match="not open"):
        arm.read()


# --------------------------------------------------------------------------------------------
# EtherCAT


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
