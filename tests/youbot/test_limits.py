"""Joint limits from the reference, target checks."""

from __future__ import annotations

import math

import pytest

from youbotloc.errors import SafetyError
from youbotloc.youbot import limits as L


def test_driver_limits_match_the_reference_table() -> None:
    expected = [(0.0101, 5.8401), (0.0101, 2.6180), (-5.0265, -0.0157), (0.0221, 3.4292),
                (0.1106, 5.6416)]
    for (lo, hi), (elo, ehi) in zip(L.DRIVER_LIMITS_RAD, expected):
        assert math.isclose(lo, elo, abs_tol=1e-4) and math.isclose(hi, ehi, abs_tol=1e-4)


def test_driver_limits_lie_inside_urdf_limits() -> None:
    for (dlo, dhi), (ulo, uhi) in zip(L.DRIVER_LIMITS_RAD, L.URDF_LIMITS_RAD):
        assert ulo <= dlo < dhi <= uhi


def test_check_target_accepts_inside_and_names_the_joint_outside() -> None:
    L.check_target((1.0, 1.0, -1.0, 1.0, 1.0), L.DRIVER_LIMITS_RAD, 0.05)
    with pytest.raises(SafetyError, match=r"arm_joint_3: target -5\.0000 rad is below the lower "
                                          r"limit -5\.0265 rad \+ margin 0\.050"):
        L.check_target((1.0, 1.0, -5.0, 1.0, 1.0), L.DRIVER_LIMITS_RAD, 0.05)
    with pytest.raises(SafetyError, match=r"arm_joint_2: .*above the upper limit 2\.6180"):
        L.check_target((1.0, 2.7, -1.0, 1.0, 1.0), L.DRIVER_LIMITS_RAD, 0.0)


def test_margin_is_applied_on_both_sides() -> None:
    lo, hi = L.DRIVER_LIMITS_RAD[0]
    L.check_target((lo + 0.051, 1, -1, 1, 1), L.DRIVER_LIMITS_RAD, 0.05)
    with pytest.raises(SafetyError, match="arm_joint_1"):
        L.check_target((lo + 0.049, 1, -1, 1, 1), L.DRIVER_LIMITS_RAD, 0.05)
    with pytest.raises(SafetyError, match="arm_joint_1"):
        L.check_target((hi - 0.049, 1, -1, 1, 1), L.DRIVER_LIMITS_RAD, 0.05)


def test_check_target_refuses_nan_and_wrong_length() -> None:
    with pytest.raises(SafetyError, match="not a finite"):
        L.check_target((1, float("nan"), -1, 1, 1), L.DRIVER_LIMITS_RAD)
    with pytest.raises(SafetyError, match="4 joint angles"):
        L.check_target((1, 1, -1, 1), L.DRIVER_LIMITS_RAD)


def test_intersect_limits_takes_the_narrowest_and_refuses_disjoint() -> None:
    got = L.intersect_limits(L.DRIVER_LIMITS_RAD, L.URDF_LIMITS_RAD)
    assert got == L.DRIVER_LIMITS_RAD
    with pytest.raises(SafetyError, match="arm_joint_1.*do not overlap"):
        L.intersect_limits(((0, 1),) * 5, ((2, 3),) * 5)


def test_tick_limits_to_rad_with_offsets() -> None:
    base = L.tick_limits_to_rad(L.TICK_LIMITS, L.GEAR_RATIOS, L.INVERTED)
    assert base == L.DRIVER_LIMITS_RAD
    shifted = L.tick_limits_to_rad(L.TICK_LIMITS, L.GEAR_RATIOS, L.INVERTED, (0.1,) * 5)
    for (a, b), (c, d) in zip(base, shifted):
        assert math.isclose(c, a + 0.1) and math.isclose(d, b + 0.1)


def test_limit_table_names() -> None:
    assert L.limit_table("urdf") == L.URDF_LIMITS_RAD
    with pytest.raises(ValueError):
        L.limit_table("nope")
