"""Safe moves against a fake arm: refusals send nothing, faults stop the arm."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tests.fakes.arm_modules import FakeArm
from youbotloc.arm_pose import motion
from youbotloc.clock import VirtualClock
from youbotloc.config.arm import DEFAULT_POSES, ArmSafetyConfig
from youbotloc.errors import DeviceStatusError, DeviceTimeoutError, SafetyError
from youbotloc.types import JointState

VIEW = DEFAULT_POSES["viewing"]
REST = DEFAULT_POSES["rest"]


@pytest.fixture
def clock() -> VirtualClock:
    return VirtualClock(10**12)


def make_arm(clock: VirtualClock, config: FakeArm.Config | None = None) -> FakeArm:
    return FakeArm(config or FakeArm.Config(), clock=clock)


def test_move_reaches_target_within_tolerance_and_reports_residual(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(speed_rad_s=1.0))
    safety = ArmSafetyConfig(max_speed_rad_s=0.5, tolerance_rad=0.01)
    result = motion.move_to(arm, VIEW, safety, clock)
    assert result.reached
    assert result.max_residual_rad <= 0.01
    assert np.allclose(result.final, arm.q)
    # one synchronised trajectory: every command is on the straight line start -> target
    cmds = np.array(arm.commands)
    delta = np.subtract(VIEW, REST)
    frac = (cmds - np.asarray(REST)) / delta
    assert np.allclose(frac, frac[:, :1], atol=1e-9)
    # speed limited: consecutive set-points at 50 Hz differ by at most 0.5 rad/s * 20 ms
    assert np.max(np.abs(np.diff(cmds, axis=0))) <= 0.5 * 0.02 + 1e-9
    # duration matches the plan (the longest joint move at 0.5 rad/s plus the ramps)
    longest = float(np.max(np.abs(delta)))
    assert result.duration_s >= longest / 0.5


def test_out_of_limit_target_sends_no_motion_frame(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    bad = (VIEW[0], VIEW[1], -5.2, VIEW[3], VIEW[4])
    with pytest.raises(SafetyError, match="arm_joint_3.*lower limit"):
        motion.move_to(arm, bad, ArmSafetyConfig(), clock)
    assert arm.commands == []


def test_target_within_limit_but_inside_margin_is_refused(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    hi = 3.4292  # joint 4's driver upper limit
    with pytest.raises(SafetyError, match="arm_joint_4.*margin 0.100"):
        motion.move_to(arm, (*VIEW[:3], hi - 0.05, VIEW[4]), ArmSafetyConfig(margin_rad=0.1),
                       clock)
    assert arm.commands == []


def test_configured_limits_override_narrows_the_range(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    narrow = ((0.0, 3.0), (0.0, 2.0), (-3.0, 0.0), (0.0, 3.0), (0.0, 3.0))
    with pytest.raises(SafetyError, match="arm_joint_4"):
        motion.move_to(arm, VIEW, ArmSafetyConfig(limits_rad=narrow), clock)
    assert arm.commands == []


def test_uncalibrated_arm_is_refused(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(calibrated=False))
    with pytest.raises(SafetyError, match="not calibrated"):
        motion.move_to(arm, VIEW, ArmSafetyConfig(), clock)
    assert arm.commands == []


def test_error_flags_before_the_move_refuse_it(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(flags_after_commands=0, flags=(0, 0x8, 0, 0, 0)))
    arm.error_flags = [0, 0x8, 0, 0, 0]
    with pytest.raises(DeviceStatusError, match="arm_joint_2: OVER_TEMPERATURE"):
        motion.move_to(arm, VIEW, ArmSafetyConfig(), clock)
    assert arm.commands == []


def test_status_bits_are_not_errors(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    arm.error_flags = [0x4000 | 0x8000 | 0x400] * 5
    assert motion.move_to(arm, VIEW, ArmSafetyConfig(), clock).reached


def test_error_flags_during_move_stop_the_arm(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(flags_after_commands=10, flags=(0, 0, 0x1, 0, 0)))
    with pytest.raises(DeviceStatusError, match="during the move: arm_joint_3: OVER_CURRENT"):
        motion.move_to(arm, VIEW, ArmSafetyConfig(), clock)
    assert arm.stops == 1
    assert len(arm.commands) == 10


def test_stalled_joint_times_out_and_stops(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(stall_joint=1))
    safety = ArmSafetyConfig(max_tracking_error_rad=0.0, move_timeout_s=5.0)
    t0 = clock.now_ns()
    with pytest.raises(DeviceTimeoutError, match=r"within 5 s .*arm_joint_2 off by 0\.5400"):
        motion.move_to(arm, VIEW, safety, clock)
    assert arm.stops == 1
    assert 5.0 <= (clock.now_ns() - t0) / 1e9 < 5.1


def test_stalled_joint_trips_the_tracking_check_early(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(stall_joint=1))
    safety = ArmSafetyConfig(max_tracking_error_rad=0.1)
    with pytest.raises(DeviceStatusError, match="arm_joint_2 is 0.1.* behind its trajectory"):
        motion.move_to(arm, VIEW, safety, clock)
    assert arm.stops == 1


def test_ctrl_c_during_move_stops_the_arm(clock: VirtualClock) -> None:
    arm = make_arm(clock)

    def interrupt(n: int) -> None:
        if n == 5:
            raise KeyboardInterrupt

    arm.on_command = interrupt
    with pytest.raises(KeyboardInterrupt):
        motion.move_to(arm, VIEW, ArmSafetyConfig(), clock)
    assert arm.stops == 1
    assert len(arm.commands) == 5
    assert arm.target == arm.q  # stop holds the current position


def test_cancel_event_stops_the_arm(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    cancel = threading.Event()
    arm.on_command = lambda n: cancel.set() if n == 3 else None
    with pytest.raises(KeyboardInterrupt):
        motion.move_to(arm, VIEW, ArmSafetyConfig(), clock, cancel=cancel)
    assert arm.stops == 1 and len(arm.commands) == 3


def test_speed_above_the_configured_maximum_is_refused(clock: VirtualClock) -> None:
    arm = make_arm(clock)
    with pytest.raises(SafetyError, match="speed 2.0"):
        motion.move_to(arm, VIEW, ArmSafetyConfig(max_speed_rad_s=0.5), clock, speed_rad_s=2.0)
    assert arm.commands == []


def test_slower_speed_takes_longer(clock: VirtualClock) -> None:
    fast = motion.move_to(make_arm(clock), VIEW, ArmSafetyConfig(), clock)
    slow = motion.move_to(make_arm(clock), VIEW, ArmSafetyConfig(), clock, speed_rad_s=0.25)
    assert slow.duration_s > 1.8 * fast.duration_s


def test_already_there_sends_one_frame(clock: VirtualClock) -> None:
    arm = make_arm(clock, FakeArm.Config(start=VIEW))
    result = motion.move_to(arm, VIEW, ArmSafetyConfig(), clock)
    assert result.frames_sent == 1 and result.max_residual_rad == 0.0


def test_error_report_names_only_the_faults_and_unknown_bits_once() -> None:
    state = JointState(0, "host", (0.0,) * 5, (0.0,) * 5,
                       (0, 0x1 | 0x4000 | 0x100000, 0x8000, 0, 0x20 | 0x10000))
    assert motion.error_report(state) == ("arm_joint_2: OVER_CURRENT; "
                                          "arm_joint_5: HALL_SENSOR_ERROR, TIMEOUT")
