"""PnP on known 3D points: exact poses, degenerate cases, the covariance and the planar maths."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.localize import synth
from youbotloc.geometry import camera_planar, planar_to_matrix
from youbotloc.localize.pnp import planar_cov, solve, t_map_cam_of
from youbotloc.types import Pose2D
from youbotloc.youbot.kinematics import camera_pose_2d


def _scene(seed: int = 0, n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = synth.camera(2.0, 0.5, 0.3)
    pts = synth.random_points(rng, n, (2.0, 0.5))
    pts = np.array([p for p in pts])
    # rotate the points into the camera's heading so they are in view
    c, s = math.cos(0.3), math.sin(0.3)
    rel = pts[:, :2] - (2.0, 0.5)
    pts[:, :2] = (2.0, 0.5) + rel @ np.array([[c, s], [-s, c]])
    uv, ok = synth.project(t, pts)
    return t, pts[ok], uv[ok]


def test_exact_pose_from_exact_points_with_outliers() -> None:
    t_true, pts, uv = _scene()
    rng = np.random.default_rng(1)
    bad = rng.choice(len(uv), len(uv) // 4, replace=False)
    uv = uv.copy()
    uv[bad] = rng.uniform((0, 0), (synth.W, synth.H), (bad.size, 2))  # 25 % wrong matches
    res = solve(pts, uv, synth.K, ransac_px=2.0, iters=300)
    assert res.ok, res.reason
    t = res.t_map_cam
    assert np.linalg.norm(t[:3, 3] - t_true[:3, 3]) < 1e-4            # sub-millimetre
    dr = t[:3, :3].T @ t_true[:3, :3]
    ang = math.degrees(math.acos(min(1.0, (np.trace(dr) - 1) / 2)))
    assert ang < 0.01
    assert res.inliers >= len(uv) - bad.size - 2 and res.inliers <= len(uv) - bad.size + 5
    assert res.reproj_px < 1e-3


def test_magsac_gives_the_same_pose() -> None:
    t_true, pts, uv = _scene(2)
    res = solve(pts, uv, synth.K, ransac_px=2.0, iters=300, method="magsac")
    assert res.ok
    assert np.linalg.norm(res.t_map_cam[:3, 3] - t_true[:3, 3]) < 1e-4


def test_three_points_and_collinear_points_are_refused() -> None:
    _, pts, uv = _scene()
    assert solve(pts[:3], uv[:3], synth.K, ransac_px=2.0, iters=100).reason == "too_few_inliers"
    line = np.stack([np.linspace(1, 5, 50), np.full(50, 0.2), np.full(50, 0.4)], axis=1)
    uv_line, _ = synth.project(synth.camera(0.0, 0.0, 0.0), line)
    assert solve(line, uv_line, synth.K, ransac_px=2.0, iters=100).reason == "degenerate"


def test_covariance_is_of_the_order_of_the_actual_errors() -> None:
    """Pixel noise of 0.5 px: the predicted planar standard deviations match the spread of
    the errors over repeated solves within a factor of 2."""
    t_true, pts, uv = _scene(3, 300)
    true_p = camera_planar(t_true)
    rng = np.random.default_rng(4)
    errs, sds = [], []
    for _ in range(40):
        noisy = uv + rng.normal(0, 0.5, uv.shape)
        res = solve(pts, noisy, synth.K, ransac_px=3.0, iters=200)
        assert res.ok and res.rvec is not None and res.tvec is not None and res.cov6 is not None
        p = camera_planar(res.t_map_cam)
        errs.append((p.x - true_p.x, p.y - true_p.y, p.yaw - true_p.yaw))
        sds.append(np.sqrt(np.diag(planar_cov(res.rvec, res.tvec, res.cov6, camera_planar))))
    actual = np.std(np.array(errs), axis=0)
    predicted = np.mean(np.array(sds), axis=0)
    ratio = predicted / actual
    assert np.all(ratio > 0.5) and np.all(ratio < 2.0), ratio


def test_planar_covariance_matches_monte_carlo() -> None:
    t = synth.camera(1.0, -0.5, 2.0)
    r = np.linalg.inv(t)
    import cv2
    rvec = cv2.Rodrigues(r[:3, :3])[0].reshape(3)
    tvec = r[:3, 3]
    a = np.random.default_rng(5).normal(size=(6, 6))
    cov6 = (a @ a.T) * 1e-6
    got = planar_cov(rvec, tvec, cov6, camera_planar)
    rng = np.random.default_rng(6)
    samples = rng.multivariate_normal(np.concatenate([rvec, tvec]), cov6, 20000)
    p0 = camera_planar(t)
    d = []
    for s in samples:
        p = camera_planar(t_map_cam_of(s[:3], s[3:]))
        d.append((p.x - p0.x, p.y - p0.y, math.remainder(p.yaw - p0.yaw, 2 * math.pi)))
    mc = np.cov(np.array(d).T)
    assert np.allclose(got, mc, rtol=0.1, atol=1e-3 * np.abs(mc).max())


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-20, 20), y=st.floats(-20, 20), yaw=st.floats(-math.pi, math.pi),
       mx=st.floats(-0.5, 0.5), my=st.floats(-0.5, 0.5), myaw=st.floats(-math.pi, math.pi),
       tilt=st.floats(-0.6, 0.6))
def test_base_pose_comes_back_through_the_mount(x: float, y: float, yaw: float, mx: float,
                                                my: float, myaw: float, tilt: float) -> None:
    """A base pose -> T_map_cam through a tilted mount -> the localizer's base conversion."""
    from youbotloc.localize.localizer import MapLocalizer

    c, s = math.cos(tilt), math.sin(tilt)
    tilt_m = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    t_bc = planar_to_matrix(mx, my, myaw, 0.5)
    t_bc[:3, :3] = t_bc[:3, :3] @ synth.R_BASE_OPT @ tilt_m
    t_map_cam = planar_to_matrix(x, y, yaw) @ t_bc
    conv = MapLocalizer.__new__(MapLocalizer)
    conv._offset = camera_pose_2d(t_bc)
    got = MapLocalizer.to_label(conv, t_map_cam)
    assert math.hypot(got.x - x, got.y - y) < 1e-9
    assert abs(math.remainder(got.yaw - yaw, 2 * math.pi)) < 1e-9
    conv._offset = None
    cam = MapLocalizer.to_label(conv, t_map_cam)
    assert cam == camera_planar(t_map_cam) and isinstance(cam, Pose2D)
