"""The motor controller table: units against the reference's numbers, int32 counters, flags."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.youbot import limits, mecanum, motors
from youbotloc.youbot.motors import ErrorFlags

i32 = st.integers(-(1 << 31), (1 << 31) - 1)
u32 = st.integers(0, (1 << 32) - 1)
GEARS = st.sampled_from((*limits.GEAR_RATIOS, mecanum.GEAR_RATIO))


def test_ticks_per_radian_from_the_reference() -> None:
    # reference §4.1 [derived]: 99 312.7 ticks/rad for joints 1-2, 63 662.0 for joint 3,
    # 45 200.0 for joints 4-5 (= 4000 / (2 pi) * 156, * 100, * 71)
    assert math.isclose(abs(motors.rad_to_ticks(1.0, 1 / 156, True)), 99313, abs_tol=1)
    assert math.isclose(abs(motors.rad_to_ticks(1.0, 1 / 100, False)), 63662, abs_tol=1)
    assert math.isclose(abs(motors.rad_to_ticks(1.0, 1 / 71, True)), 45200, abs_tol=1)


def test_wheel_units_from_the_reference() -> None:
    # reference §1.1 [derived]: one wheel revolution = 4000 / (364/9405) = 103 351.6 ticks,
    # one tick = 2.888e-6 m at the rim, motor 1 rpm = 1.925e-4 m/s at the rim (r = 0.0475 m)
    g, r = 364 / 9405, 0.0475
    assert motors.ticks_to_rad(103_351.6, g) == pytest.approx(2 * math.pi, rel=1e-6)
    assert motors.ticks_to_rad(1, g) * r == pytest.approx(2.888e-6, rel=1e-3)
    assert motors.rpm_to_rad_s(1, g) * r == pytest.approx(1.925e-4, rel=1e-3)
    # the rpm set-point for 80/19 rad/s (0.2 m/s / 0.0475 m) worked by hand:
    # 80/19 * 60 / (2 pi * 364/9405) = 4800 * 9405 / (19 * 364 * 2 pi) = 1038.88 -> 1039
    assert round(motors.rad_s_to_rpm(80 / 19, g)) == 1039


def test_inverted_joint_sign() -> None:
    assert motors.ticks_to_rad(-1000, 1 / 156, True) > 0
    assert motors.ticks_to_rad(-1000, 1 / 100, False) < 0
    assert motors.rpm_to_rad_s(60, 1 / 100, True) == pytest.approx(-2 * math.pi / 100)


@given(i32, GEARS, st.booleans())
def test_ticks_round_trip(ticks: int, gear: float, inv: bool) -> None:
    angle = motors.ticks_to_rad(ticks, gear, inv)
    assert motors.rad_to_ticks(angle, gear, inv) == ticks
    assert motors.rad_to_ticks_float(angle, gear, inv) == pytest.approx(ticks, abs=1e-6)


@given(st.integers(-20_000, 20_000), GEARS, st.booleans())
def test_rpm_round_trip(rpm: int, gear: float, inv: bool) -> None:
    w = motors.rpm_to_rad_s(rpm, gear, inv)
    assert round(motors.rad_s_to_rpm(w, gear, inv)) == rpm


@given(st.floats(-1e3, 1e3, allow_nan=False), GEARS, st.booleans())
def test_angle_round_trip_within_half_a_tick(angle: float, gear: float, inv: bool) -> None:
    back = motors.ticks_to_rad(motors.rad_to_ticks(angle, gear, inv), gear, inv)
    assert abs(back - angle) <= motors.ticks_to_rad(0.5, gear) + 1e-12


@given(i32, st.integers(-(1 << 30), 1 << 30))
def test_unwrap_int32(start: int, step: int) -> None:
    end = (start + step + (1 << 31)) % (1 << 32) - (1 << 31)
    assert motors.wrap_int32(start + step) == end
    assert motors.unwrap_int32(start, end) == step


def test_wrap_int32_edges() -> None:
    assert motors.wrap_int32((1 << 31) - 1) == (1 << 31) - 1
    assert motors.wrap_int32(1 << 31) == -(1 << 31)
    assert motors.wrap_int32(-(1 << 31) - 1) == (1 << 31) - 1
    assert motors.unwrap_int32((1 << 31) - 1, -(1 << 31)) == 1


def test_flag_table_is_the_reference_table() -> None:
    # reference §2.2 (MailboxErrorFlags)
    assert {f.name: int(f) for f in ErrorFlags} == {
        "OVER_CURRENT": 0x1, "UNDER_VOLTAGE": 0x2, "OVER_VOLTAGE": 0x4,
        "OVER_TEMPERATURE": 0x8, "MOTOR_HALTED": 0x10, "HALL_SENSOR_ERROR": 0x20,
        "VELOCITY_MODE": 0x200, "POSITION_MODE": 0x400, "TORQUE_MODE": 0x800,
        "POSITION_REACHED": 0x4000, "INITIALIZED": 0x8000, "TIMEOUT": 0x10000,
        "I2T_EXCEEDED": 0x20000}
    assert motors.FAULT_MASK == 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x10000 | 0x20000
    assert motors.STATUS_MASK == 0x10 | 0x200 | 0x400 | 0x800 | 0x4000 | 0x8000


def test_flag_names_one_naming_of_unknown_bits() -> None:
    assert motors.flag_names(0x4000 | 0x8000 | 0x40) == ["POSITION_REACHED", "INITIALIZED",
                                                          "BIT_0x40"]
    assert motors.flag_names(0x1 | 0x4000 | 0x100000) == ["OVER_CURRENT", "POSITION_REACHED",
                                                          "BIT_0x100000"]
    assert motors.flag_names(0x80000000 | 0x2000) == ["BIT_0x2000", "BIT_0x80000000"]
    assert motors.fault_names(0x4000 | 0x8000 | 0x10) == []
    assert motors.fault_names(0x2 | 0x20) == ["UNDER_VOLTAGE", "HALL_SENSOR_ERROR"]
    assert motors.flag_names(0) == [] and motors.fault_names(0) == []


def _bit_of(name: str) -> int:
    return int(name[4:], 16) if name.startswith("BIT_0x") else int(ErrorFlags[name])


@given(u32)
def test_flag_names_round_trip(word: int) -> None:
    names = motors.flag_names(word)
    bits = [_bit_of(n) for n in names]
    assert sum(bits) == word and len(set(bits)) == len(bits)
    named = [b for b, n in zip(bits, names) if not n.startswith("BIT_")]
    assert bits == sorted(named) + sorted(set(bits) - set(named))  # named first, bit order
    faults = motors.fault_names(word)
    assert sum(_bit_of(n) for n in faults) == word & motors.FAULT_MASK
    assert all(n in names for n in faults)
