"""The wheel-base framework (``WheelBase``) on a backend that replays scripted raw reads.

Expected values are worked by hand from the reference's numbers (§1.3, §2.3: 4000 encoder
ticks per motor turn, gear 364/9405, wheel radius 0.0475 m), not from the code under test.
"""

from __future__ import annotations

import math
import os

import pytest

from youbotloc.clock import MonotonicClock, VirtualClock
from youbotloc.config import PluginSpec
from youbotloc.drivers.wheelbase import Quad, RawWheels, WheelBase, WheelBaseConfig
from youbotloc.errors import DeviceStatusError, SafetyError
from youbotloc.registry import DeviceContext, create

#: one motor turn of encoder ticks, in wheel radians: 2 pi * 364/9405
TURN_RAD = 2 * math.pi * 364 / 9405


class _Scripted(WheelBase[WheelBaseConfig]):
    """Hardware hooks only: each read pops the next raw read and takes ``read_ns`` of the
    virtual clock; sent rpm set-points are kept in ``sent``."""

    def __init__(self, raws: list[RawWheels], clock: VirtualClock, read_ns: int = 0, *,
                 command_timeout_s: float = 0.5, fail_on_fault: bool = False) -> None:
        config = WheelBaseConfig(command_timeout_s=command_timeout_s, fail_on_fault=fail_on_fault)
        super().__init__(config, DeviceContext(clock=clock))
        self._raws = list(raws)
        self._vclock = clock
        self._read_ns = read_ns
        self.sent: list[Quad] = []

    def _open_backend(self) -> None:
        pass

    def _close_backend(self) -> None:
        pass

    def _read_raw(self) -> RawWheels:
        self._vclock.advance(self._read_ns)
        return self._raws.pop(0) if len(self._raws) > 1 else self._raws[0]

    def _send_rpm(self, rpm: Quad) -> None:
        self.sent.append(rpm)


def _still(flags: Quad = (0, 0, 0, 0)) -> RawWheels:
    return RawWheels((0, 0, 0, 0), (0, 0, 0, 0), flags)


def test_reads_are_stamped_at_the_midpoint_unless_the_backend_knows_better() -> None:
    clock = VirtualClock(1_000_000_000)
    remote = RawWheels((0, 0, 0, 0), (0, 0, 0, 0), t_ns=42, clock="remote")
    with _Scripted([_still(), remote], clock, read_ns=2_000_000) as base:
        s = base.read()
        assert (s.t_ns, s.clock) == (1_001_000_000, clock.name)
        s = base.read()
        assert (s.t_ns, s.clock, s.odometry.clock) == (42, "remote", "remote")


def test_wheel_angles_count_from_the_first_read_and_across_the_int32_wrap() -> None:
    top = (1 << 31) - 1000
    raws = [RawWheels((top, 5, -7, 0), (0, 0, 0, 0)),
            RawWheels((-(1 << 31) + 3000, 4005, -4007, 8000), (0, 0, 0, 0))]
    with _Scripted(raws, VirtualClock()) as base:
        assert base.read().wheels.angle_rad == (0.0, 0.0, 0.0, 0.0)
        s = base.read()
        # LF stepped 1000 ticks up to 2**31 - 1 and 3000 more: one turn (4000 ticks)
        assert s.wheels.angle_rad == pytest.approx((TURN_RAD, TURN_RAD, -TURN_RAD, 2 * TURN_RAD))
        assert s.wheels.ticks[0] == -(1 << 31) + 3000 and base.stats.wraps == 1


def test_a_twist_beyond_the_limits_sends_nothing() -> None:
    with _Scripted([_still()], VirtualClock()) as base:
        with pytest.raises(SafetyError, match="max_linear_m_s"):
            base.set_velocity(0.9, 0.0, 0.0)
        with pytest.raises(SafetyError, match="max_angular_rad_s"):
            base.set_velocity(0.0, 0.0, 1.6)
        assert base.sent == []
        # vx = 0.2 m/s: each wheel 0.2 / 0.0475 rad/s = 1038.88 motor rpm, LF and LB backwards
        base.set_velocity(0.2, 0.0, 0.0)
        assert base.sent == [(-1039, 1039, -1039, 1039)]


def test_a_stale_command_is_stopped_before_the_next_read() -> None:
    clock = VirtualClock()
    with _Scripted([_still()], clock, command_timeout_s=0.2) as base:
        base.set_velocity(0.0, 0.3, 0.0)
        clock.advance(199_000_000)
        base.read()
        assert len(base.sent) == 1 and base.stats.command_timeouts == 0
        clock.advance(2_000_000)
        base.read()
        assert base.sent[-1] == (0, 0, 0, 0) and base.stats.command_timeouts == 1


def test_a_fault_stops_a_moving_base_and_can_be_fatal() -> None:
    over_current_rf = (0, 0x1, 0, 0)
    with _Scripted([_still(), _still(over_current_rf)], VirtualClock()) as base:
        base.set_velocity(0.1, 0.0, 0.0)
        base.read()
        s = base.read()
        assert s.wheels.error_flags == over_current_rf and base.faults["RF"] == ["OVER_CURRENT"]
        assert base.sent[-1] == (0, 0, 0, 0) and base.stats.faults_seen == 1
    with _Scripted([_still(over_current_rf)], VirtualClock(), fail_on_fault=True) as base:
        with pytest.raises(DeviceStatusError, match="RF: OVER_CURRENT"):
            base.read()


@pytest.mark.hardware
def test_real_base_reads() -> None:
    """Opt-in: YOUBOTLOC_HARDWARE=1 YOUBOTLOC_BASE_PLUGIN=tmcl_serial|tmcl_can|ethercat and
    YOUBOTLOC_BASE_DEVICE=/dev/ttyUSB0 | can0 | eth0. Reads only; nothing moves."""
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
