"""The joint-arm framework (``JointArm``) on a backend that holds scripted encoder readings.

Expected values are worked by hand from the reference's numbers (§2.3, §4.1: 4000 encoder
ticks per motor turn, gear ratios 1/156, 1/156, 1/100, 1/71, 1/71, joints 1, 2, 4 and 5
inverted, the tick limits of ``youbot-manipulator.cfg``), not from the code under test.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest

from youbotloc.clock import VirtualClock
from youbotloc.drivers.jointarm import ArmJointsConfig, JointArm, RawJoints
from youbotloc.errors import DeviceIOError, SafetyError
from youbotloc.registry import DeviceContext

#: encoder ticks per radian of joint 1 (gear 1/156): 156 * 4000 / (2 pi)
J1_TICKS_PER_RAD = 156 * 4000 / (2 * math.pi)


class _Held(JointArm[ArmJointsConfig]):
    """Hardware hooks only: the encoders read ``ticks``; set-points are kept in ``sent``."""

    def __init__(self, ticks: Sequence[int], *, calibrated: bool = True,
                 offsets_rad: tuple[float, ...] = (0.0,) * 5) -> None:
        super().__init__(ArmJointsConfig(offsets_rad=offsets_rad),
                         DeviceContext(clock=VirtualClock(3_000)))
        self.ticks = tuple(ticks)
        self.rpm = (0, 0, 0, 0, 0)
        self.calibrated = calibrated
        self.sent: list[tuple[int, ...]] = []

    def _open_backend(self) -> None:
        pass

    def _close_backend(self) -> None:
        pass

    def _read_raw(self) -> RawJoints:
        return RawJoints(self.ticks, self.rpm)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        self.sent.append(tuple(ticks))

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        return (self.calibrated,) * 5


INSIDE = (-100_000, -100_000, -100_000, -100_000, -100_000)


def test_reads_convert_with_gear_inversion_and_offset() -> None:
    arm = _Held((-round(J1_TICKS_PER_RAD), *INSIDE[1:]), offsets_rad=(0.1, 0, 0, 0, 0))
    arm.rpm = (0, 0, 1000, 0, 0)
    with arm:
        s = arm.read()
    # joint 1 is inverted: -99311 ticks is +1 rad, plus the 0.1 rad offset
    assert s.position_rad[0] == pytest.approx(1.1, abs=1e-5)
    # joint 3 (gear 1/100, not inverted): 1000 motor rpm = 1000 * 2 pi / 60 / 100 rad/s
    assert s.velocity_rad_s[2] == pytest.approx(2 * math.pi / 6)
    assert (s.t_ns, s.calibrated) == (3_000, True)


def test_set_points_go_out_in_ticks_only_when_every_joint_is_inside() -> None:
    with _Held(INSIDE) as arm:
        q = list(arm.read().position_rad)
        arm.command_positions(q)
        assert arm.sent == [INSIDE]
        q[3] = 3.6  # joint 4 (gear 1/71, inverted): -3.6 * 71 * 4000 / (2 pi) = -162720 ticks
        with pytest.raises(SafetyError, match=r"arm_joint_4: set-point 3.6000 rad = -162720 "
                                              r"ticks is outside the tick limits"):
            arm.command_positions(q)
        with pytest.raises(SafetyError, match="not finite"):
            arm.command_positions([math.nan, *q[1:]])
        assert arm.sent == [INSIDE]
        arm.stop()  # hold: the readings go back out as set-points
        assert arm.sent == [INSIDE, INSIDE]


def test_an_uncalibrated_or_closed_arm_sends_nothing() -> None:
    arm = _Held(INSIDE, calibrated=False)
    with pytest.raises(DeviceIOError, match="_Held is not open"):
        arm.read()
    with arm:
        assert not arm.read().calibrated
        with pytest.raises(SafetyError, match="not calibrated"):
            arm.command_positions(arm.read().position_rad)
    assert arm.sent == []
