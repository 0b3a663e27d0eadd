"""The TMCL arms (``tmcl_serial``, ``tmcl_can``) on fake TMCL arm modules (pty, virtual CAN).

The real transports, the real driver and the real safe-motion code run on top of fakes that
speak the protocol; the tests look at the frames the modules received.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import pytest

from tests.fakes.arm_modules import STATUS_PARAM, ArmModuleSet, youbot_arm_modules
from tests.fakes.tmcl_module import CanTmclServer, PtyTmclServer
from youbotloc.arm_pose import motion
from youbotloc.clock import VirtualClock
from youbotloc.config import DEFAULT_POSES, PluginSpec, loads_config
from youbotloc.config.arm import ArmSafetyConfig
from youbotloc.drivers.tmcl import AxisParam, Command
from youbotloc.drivers.tmcl_arm import TmclArm, TmclSerialArm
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


def test_not_open_is_an_error(vclock: VirtualClock) -> None:
    arm = TmclSerialArm(TmclSerialArm.Config(), DeviceContext(clock=vclock))
    with pytest.raises(DeviceIOError, match="not open"):
        arm.read()
