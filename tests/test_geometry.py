"""youbotloc.geometry: hand-worked cases and Hypothesis properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.geometry import (
    camera_planar,
    compose,
    gravity_alignment,
    inverse,
    planar_to_matrix,
    wrap_angle,
    wrap_deg,
    wrap_rad,
    yaw_error_deg,
)
from youbotloc.types import Pose2D

angles = st.floats(-50.0, 50.0, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False)


@pytest.mark.parametrize(("a", "want"), [(0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi),
                                         (3 * math.pi, math.pi), (-0.5, -0.5),
                                         (2 * math.pi + 0.25, 0.25)])
def test_wrap_hand_worked(a: float, want: float) -> None:
    assert wrap_angle(a) == pytest.approx(want, abs=1e-12)


@given(angles)
def test_wrap_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)


@given(st.lists(angles, min_size=1, max_size=20))
def test_array_wrap_agrees_with_the_scalar_one(a: list[float]) -> None:
    w = wrap_rad(np.array(a))
    assert np.all((w > -math.pi) & (w <= math.pi))
    for got, x in zip(w, a):
        assert math.isclose(got, wrap_angle(x), abs_tol=1e-9) or \
            abs(abs(got) - math.pi) < 1e-9  # the cut at +-pi itself


def test_compose_hand_worked() -> None:
    # a robot at (1, 2) facing +y; a point 1 m ahead of it and 0.5 m to its left
    p = compose(Pose2D(1.0, 2.0, math.pi / 2), Pose2D(1.0, 0.5, 0.0))
    assert (p.x, p.y, p.yaw) == pytest.approx((0.5, 3.0, math.pi / 2))


@given(coords, coords, angles)
def test_compose_with_inverse_is_identity(x: float, y: float, yaw: float) -> None:
    a = Pose2D(x, y, yaw)
    e = compose(a, inverse(a))
    assert (e.x, e.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert abs(wrap_angle(e.yaw)) < 1e-9


@given(coords, coords, angles, coords, coords, angles)
def test_compose_matches_matrices(x1: float, y1: float, t1: float, x2: float, y2: float,
                                  t2: float) -> None:
    m = planar_to_matrix(x1, y1, t1) @ planar_to_matrix(x2, y2, t2)
    p = compose(Pose2D(x1, y1, t1), Pose2D(x2, y2, t2))
    assert (m[0, 3], m[1, 3]) == pytest.approx((p.x, p.y), abs=1e-7)
    assert math.atan2(m[1, 0], m[0, 0]) == pytest.approx(p.yaw, abs=1e-9) or \
        abs(abs(p.yaw) - math.pi) < 1e-9


def test_camera_planar_of_a_forward_looking_camera() -> None:
    # optical z along map +y, x along map +x... i.e. the camera looks along +y, tilted 30 deg
    # down; its planar heading is +90 deg whatever the tilt
    tilt = math.radians(30)
    z = np.array([0.0, math.cos(tilt), -math.sin(tilt)])
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.column_stack([x, y, z])
    t[:3, 3] = (2.0, -1.0, 0.6)
    p = camera_planar(t)
    assert (p.x, p.y, p.yaw) == pytest.approx((2.0, -1.0, math.pi / 2))


def test_camera_planar_looking_straight_down_uses_image_up() -> None:
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # z down, image y along -y: image up is +y
    assert camera_planar(t).yaw == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("up", [(0, 0, 1), (0, -1, 0), (0, 1, 0), (1, 0, 0), (0, 0, -1),
                                (0.3, -0.9, 0.2)])
def test_gravity_alignment_takes_up_to_z(up: tuple[float, float, float]) -> None:
    r = gravity_alignment(np.array(up, float))
    u = np.asarray(up, float) / np.linalg.norm(up)
    np.testing.assert_allclose(r @ u, (0.0, 0.0, 1.0), atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_gravity_alignment_of_minus_y_is_a_quarter_turn_about_x() -> None:
    # the OpenCV camera convention "y down": up is -y; a -90 deg turn about x takes -y to +z
    # (Rx(-90) = [[1, 0, 0], [0, cos, -sin], [0, sin, cos]] with sin = -1)
    np.testing.assert_allclose(gravity_alignment(np.array([0.0, -1.0, 0.0])),
                               [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)


def test_gravity_alignment_refuses_zero_and_nan() -> None:
    for bad in ((0.0, 0.0, 0.0), (float("nan"), 0.0, 1.0)):
        with pytest.raises(ValueError):
            gravity_alignment(np.array(bad))


@given(st.floats(-1e6, 1e6))
def test_wrap_deg_range(a: float) -> None:
    w = wrap_deg(a)
    assert -180.0 < w <= 180.0
    assert (w - a) % 360.0 == pytest.approx(0.0, abs=1e-6) or \
        (w - a) % 360.0 == pytest.approx(360.0, abs=1e-6)


@pytest.mark.parametrize(("a", "want"), [(0.0, 0.0), (180.0, 180.0), (-180.0, 180.0),
                                         (190.0, -170.0), (540.0, 180.0), (-190.0, 170.0),
                                         (721.0, 1.0), (359.5, -0.5), (-0.0, -0.0)])
def test_wrap_deg_by_hand(a: float, want: float) -> None:
    assert wrap_deg(a) == want  # exact: whole degrees stay whole


@given(st.floats(-1e4, 1e4))
def test_wrap_deg_agrees_with_wrap_angle(a: float) -> None:
    w = math.radians(wrap_deg(a))
    r = wrap_angle(math.radians(a))
    assert abs(math.remainder(w - r, 2 * math.pi)) < 1e-9


# -- pose errors (thesis eq. 4.3, 4.4): hand-worked values and properties --------------------

@pytest.mark.parametrize("pred,true,err", [
    (179.0, -179.0, 2.0),
    (-179.0, 179.0, 2.0),
    (350.0, 10.0, 20.0),
    (0.0, 180.0, 180.0),
    (-90.0, 90.0, 180.0),
    (45.0, -45.0, 90.0),
    (10.0, 10.0, 0.0),
    (720.5, 0.0, 0.5),
    (-170.0, 100.0, 90.0),
])
def test_yaw_error_hand_worked(pred: float, true: float, err: float) -> None:
    assert yaw_error_deg(np.array([pred]), np.array([true]))[0] == pytest.approx(err)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-1e4, 1e4), b=st.floats(-1e4, 1e4), k=st.integers(-5, 5))
def test_yaw_error_properties(a: float, b: float, k: int) -> None:
    e = yaw_error_deg(np.array([a]), np.array([b]))[0]
    assert 0.0 <= e <= 180.0
    assert e == pytest.approx(yaw_error_deg(np.array([b]), np.array([a]))[0], abs=1e-6)
    assert e == pytest.approx(yaw_error_deg(np.array([a + 360.0 * k]), np.array([b]))[0],
                              abs=1e-6)
