"""Depth points: edges and holes, and depth images moved into the colour camera."""

from __future__ import annotations

import numpy as np
import pytest

from youbotloc.localize import points3d

K = (300.0, 300.0, 159.5, 119.5)
W, H = 320, 240


def test_points_next_to_a_depth_edge_or_a_hole_are_dropped() -> None:
    depth = np.full((H, W), 2000, np.uint16)   # a wall 2 m ahead
    depth[:, 200:] = 4000                      # a step to 4 m from column 200
    depth[100:110, 50:60] = 0                  # a hole
    xy = np.array([[100.0, 50.0], [199.0, 50.0], [201.0, 50.0], [205.0, 50.0],
                   [61.0, 105.0], [64.0, 105.0]], np.float32)
    pts = points3d.from_depth(depth, 0.001, xy, K, 0.2, 10.0, edge_px=2)
    ok = np.all(np.isfinite(pts), axis=1)
    # a 5 x 5 window reaching over the step or into the hole: dropped; clear of it: kept
    assert ok.tolist() == [True, False, False, True, False, True]
    assert pts[0, 2] == pytest.approx(2.0) and pts[3, 2] == pytest.approx(4.0)


def test_points_lie_on_the_undistorted_rays() -> None:
    depth = np.full((H, W), 3000, np.uint16)
    xy_raw = np.array([[10.0, 10.0]], np.float32)
    xy_pin = np.array([[4.0, 6.0]], np.float32)  # where the lens put it
    p = points3d.from_depth(depth, 0.001, xy_raw, K, 0.2, 10.0, xy_pinhole=xy_pin)
    assert np.allclose(p[0], ((4.0 - K[2]) * 3 / K[0], (6.0 - K[3]) * 3 / K[1], 3.0))


def test_register_depth_moves_a_wall_into_the_colour_camera() -> None:
    """A fronto-parallel wall 2 m from the depth camera, which sits 0.05 m to the colour
    camera's right and 0.1 m behind it: seen from the colour camera the wall is 1.9 m away
    and shifted by fx * 0.05 / 1.9 pixels."""
    d = np.zeros((H, W), np.float32)
    d[:, :160] = 2.0                            # the wall covers the left half
    t = np.eye(4)
    t[:3, 3] = (0.05, 0.0, -0.1)                # depth camera in the colour frame
    out = points3d.register_depth(d, K, t)
    assert np.nanmax(out) == pytest.approx(1.9, abs=1e-6)
    # the wall's right border: depth column 159.5 (its last pixel's edge) at x = (159.5 -
    # cx) * 2 / fx = 0; in colour x + 0.05 at z 1.9 -> u = cx + fx * 0.05 / 1.9
    u_edge = K[2] + K[0] * 0.05 / 1.9
    row = out[120]
    filled = np.flatnonzero(row > 0)
    assert abs(filled.max() - u_edge) <= 1.0
    # the left border moves by the same amount and by the depth ratio
    u_left = K[2] + (0 - K[2]) * 2.0 / 1.9 + K[0] * 0.05 / 1.9
    assert abs(filled.min() - max(0.0, u_left)) <= 1.0
    # nothing behind the colour camera, no value that was not a depth
    vals = np.unique(out)
    assert vals[0] == 0.0 and np.allclose(vals[1:], 1.9, atol=1e-6)
