"""Mecanum kinematics and odometry against vectors worked by hand from youbot_driver's formulas.

Reference §1.3-1.5 with the ``youbot-base.cfg`` values r = 0.0475 m, L = 0.47 m, W = 0.3 m,
so ``(L + W) / (2 r) = 0.77 / 0.095 = 8.105263`` (= 154/19) and ``g = L/2 + W/2 = 0.385 m``.
Every expected number below is written out from those constants, not computed by the code
under test.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.types import Pose2D
from youbotloc.youbot import mecanum
from youbotloc.youbot.mecanum import BaseGeometry, OdometryIntegrator


def test_constants_are_the_driver_cfg() -> None:
    geo = mecanum.DEFAULT_GEOMETRY
    assert (geo.wheel_radius_m, geo.wheelbase_m, geo.track_m) == (0.0475, 0.47, 0.3)
    assert geo.gear_ratio == 364 / 9405 and geo.ticks_per_round == 4000
    assert geo.half_sum == pytest.approx(0.385)


def test_inverse_golden_vectors() -> None:
    # vx = 0.2: wX = 0.2 / 0.0475 = 80/19 = 4.210526; wheels (-wX, +wX, -wX, +wX)
    assert mecanum.inverse(0.2, 0.0, 0.0) == pytest.approx(
        (-4.210526, 4.210526, -4.210526, 4.210526), abs=1e-6)
    # vy = 0.1: wY = 0.1 / 0.0475 = 40/19 = 2.105263; wheels (+wY, +wY, -wY, -wY)
    assert mecanum.inverse(0.0, 0.1, 0.0) == pytest.approx(
        (2.105263, 2.105263, -2.105263, -2.105263), abs=1e-6)
    # wz = 0.5: wT = 8.105263 * 0.5 = 77/19 = 4.052632 on every wheel
    assert mecanum.inverse(0.0, 0.0, 0.5) == pytest.approx((4.052632,) * 4, abs=1e-6)
    # (0.1, -0.2, 0.3): wX = 40/19, wY = -80/19, wT = 0.3 * 154/19 = 46.2/19
    #   LF = (-40 - 80 + 46.2)/19 = -73.8/19 = -3.884211
    #   RF = ( 40 - 80 + 46.2)/19 =   6.2/19 =  0.326316
    #   LB = (-40 + 80 + 46.2)/19 =  86.2/19 =  4.536842
    #   RB = ( 40 + 80 + 46.2)/19 = 166.2/19 =  8.747368
    assert mecanum.inverse(0.1, -0.2, 0.3) == pytest.approx(
        (-3.884211, 0.326316, 4.536842, 8.747368), abs=1e-6)


def test_inverse_slide_ratio_divides_only_the_sideways_part() -> None:
    geo = BaseGeometry(slide_ratio=2.0)
    # wY = 0.1 / (0.0475 * 2) = 20/19 = 1.052632
    assert mecanum.inverse(0.0, 0.1, 0.0, geo) == pytest.approx(
        (1.052632, 1.052632, -1.052632, -1.052632), abs=1e-6)


def test_forward_golden_vectors() -> None:
    # w = (1, 2, 3, 4) rad/s, k = r/4 = 0.011875:
    #   vx = (-1 + 2 - 3 + 4) * k = 2 * 0.011875 = 0.02375
    #   vy = ( 1 + 2 - 3 - 4) * k = -4 * 0.011875 = -0.0475
    #   wz = ( 1 + 2 + 3 + 4) * k / 0.385 = 0.11875 / 0.385 = 0.308442
    assert mecanum.forward((1.0, 2.0, 3.0, 4.0)) == pytest.approx(
        (0.02375, -0.0475, 0.308442), abs=1e-6)
    # the inverse's hand-worked wheels of (0.1, -0.2, 0.3) give the twist back
    assert mecanum.forward((-73.8 / 19, 6.2 / 19, 86.2 / 19, 166.2 / 19)) == pytest.approx(
        (0.1, -0.2, 0.3), abs=1e-9)


def test_odometry_step_golden() -> None:
    odo = OdometryIntegrator()
    assert odo.update((5.0, -1.0, 2.0, 0.5)) == Pose2D(0.0, 0.0, 0.0)  # first call stores
    # d = (0.1, 0.3, 0.1, 0.3):
    #   dx = (-0.1 + 0.3 - 0.1 + 0.3) * 0.011875 = 0.4 * 0.011875 = 0.00475
    #   dy = ( 0.1 + 0.3 - 0.1 - 0.3) * 0.011875 = 0
    #   theta = 0.8 * 0.011875 / 0.385 = 0.0095 / 0.385 = 0.0246753   (updated FIRST)
    #   x = 0.00475 * cos(0.0246753) = 0.00475 * 0.9996956 = 0.0047486
    #   y = 0.00475 * sin(0.0246753) = 0.00475 * 0.0246728 = 0.0001172
    p = odo.update((5.1, -0.7, 2.1, 0.8))
    assert (p.x, p.y, p.yaw) == pytest.approx((0.0047486, 0.0001172, 0.0246753), abs=1e-7)
    # a second step from a turned base: pure +x wheels d = (-0.2, 0.2, -0.2, 0.2)
    #   dx = 0.8 * 0.011875 = 0.0095, dy = 0, dtheta = 0
    #   x += 0.0095 * cos(0.0246753) = 0.0094971, y += 0.0095 * sin(0.0246753) = 0.0002344
    p = odo.update((4.9, -0.5, 1.9, 1.0))
    assert (p.x, p.y, p.yaw) == pytest.approx(
        (0.0047486 + 0.0094971, 0.0001172 + 0.0002344, 0.0246753), abs=1e-7)


def test_odometry_reset_starts_from_the_pose() -> None:
    odo = OdometryIntegrator()
    odo.reset(Pose2D(1.0, 2.0, math.pi / 2))
    odo.update((0.0, 0.0, 0.0, 0.0))
    # pure +x body step of 0.0095 m, rotated by 90 degrees: +y
    p = odo.update((-0.2, 0.2, -0.2, 0.2))
    assert (p.x, p.y, p.yaw) == pytest.approx((1.0, 2.0095, math.pi / 2), abs=1e-9)


finite = st.floats(-2.0, 2.0, allow_nan=False)


@given(finite, finite, finite)
def test_forward_inverts_inverse(vx: float, vy: float, wz: float) -> None:
    w = mecanum.inverse(vx, vy, wz)
    assert mecanum.forward(w) == pytest.approx((vx, vy, wz), abs=1e-9)
