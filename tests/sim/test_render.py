"""The renderer: geometry against an independent ray cast, determinism, sane images."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.config.arm import DEFAULT_POSES, MountConfig
from youbotloc.config.sim import SimConfig
from youbotloc.sim.render import NEAR_M, Imager, Intrinsics, Renderer, _clip_near, raycast_reference
from youbotloc.sim.scene import Scene, build_scene
from youbotloc.types import Pose2D
from youbotloc.youbot.kinematics import base_in_world, camera_in_base, mount_transform

W, H = 168, 94


@pytest.fixture(scope="module")
def scene() -> Scene:
    return build_scene(SimConfig())


@pytest.fixture(scope="module")
def renderer(scene: Scene) -> Renderer:
    return Renderer(scene, Intrinsics.from_hfov(W, H))


def cam_pose(pose: Pose2D, q: Sequence[float] = DEFAULT_POSES["viewing"]) -> np.ndarray:
    m = MountConfig()
    return base_in_world(pose) @ camera_in_base(q, mount_transform(m.xyz, m.rpy))


POSES = [Pose2D(0.0, -0.75, 0.0), Pose2D(4.0, 0.0, 0.4), Pose2D(9.5, 0.75, math.pi),
         Pose2D(6.0, 0.2, math.pi / 2), Pose2D(2.0, -0.5, -2.0)]


def test_intrinsics_give_the_zed_field_of_view() -> None:
    k = Intrinsics.from_hfov(672, 376, 90.0)
    assert k.fx == pytest.approx(336.0)
    assert k.fy == k.fx
    assert 2 * math.degrees(math.atan(188 / k.fy)) == pytest.approx(58.4, abs=0.5)


@pytest.mark.parametrize("pose", POSES)
def test_fast_renderer_matches_the_ray_cast(scene: Scene, renderer: Renderer, pose: Pose2D) -> None:
    t = cam_pose(pose)
    fast = renderer.render(t).astype(int)
    ref = raycast_reference(scene, renderer.intrinsics, t).astype(int)
    diff = np.abs(fast - ref).max(axis=2)
    # bilinear vs nearest texels differ a little at edges; geometry errors would differ a lot
    assert np.mean(diff) < 11
    assert np.mean(diff > 60) < 0.05


def test_near_plane_clipping_when_looking_down_at_the_floor(scene: Scene,
                                                            renderer: Renderer) -> None:
    # camera just above the floor looking steeply down: the floor tile under it crosses the
    # near plane and must be clipped, not folded
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, -1.0, 0.0], [-0.5, 0.0, -0.866], [0.866, 0.0, -0.5]]).T
    t[:3, 3] = (3.0, 0.0, 0.3)
    fast = renderer.render(t).astype(int)
    ref = raycast_reference(scene, renderer.intrinsics, t).astype(int)
    assert np.mean(np.abs(fast - ref).max(axis=2) > 60) < 0.06


def test_different_poses_give_different_images(renderer: Renderer) -> None:
    imgs = [renderer.render(cam_pose(p)).astype(int) for p in POSES]
    for i in range(len(imgs)):
        for j in range(i + 1, len(imgs)):
            assert np.mean(np.abs(imgs[i] - imgs[j])) > 10, (i, j)
    # even a small move changes the view
    a = renderer.render(cam_pose(Pose2D(5.0, 0.0, 0.0))).astype(int)
    b = renderer.render(cam_pose(Pose2D(5.1, 0.0, 0.0))).astype(int)
    c = renderer.render(cam_pose(Pose2D(5.0, 0.0, 0.03))).astype(int)
    assert np.mean(np.abs(a - b)) > 2 and np.mean(np.abs(a - c)) > 2


def test_same_pose_and_seed_give_the_same_image(renderer: Renderer) -> None:
    t = cam_pose(POSES[1])
    a = renderer.render(t).copy()
    b = Renderer(build_scene(SimConfig()), Intrinsics.from_hfov(W, H)).render(t)
    np.testing.assert_array_equal(a, b)
    other = Renderer(build_scene(SimConfig(seed=1)), Intrinsics.from_hfov(W, H)).render(t)
    assert np.mean(np.abs(a.astype(int) - other)) > 5  # another seed, another world


def test_moving_the_arm_moves_the_view(renderer: Renderer) -> None:
    pose = Pose2D(3.0, 0.0, 0.0)
    q = list(DEFAULT_POSES["viewing"])
    a = renderer.render(cam_pose(pose, q)).astype(int)
    q[0] += 0.3  # turn the arm about its vertical axis
    b = renderer.render(cam_pose(pose, q)).astype(int)
    q2 = list(DEFAULT_POSES["viewing"])
    q2[3] += 0.2  # tilt the wrist
    c = renderer.render(cam_pose(pose, q2)).astype(int)
    assert np.mean(np.abs(a - b)) > 10
    assert np.mean(np.abs(a - c)) > 5


@pytest.mark.parametrize("pose", POSES)
def test_images_have_sane_statistics(renderer: Renderer, pose: Pose2D) -> None:
    img = renderer.render(cam_pose(pose))
    grey = img.mean(axis=2)
    assert 50 < grey.mean() < 220
    assert grey.std() > 15  # not blank or uniform
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 300
    # structure at many places: the image's quarters are not flat either
    for part in (grey[: H // 2, : W // 2], grey[: H // 2, W // 2:], grey[H // 2:, : W // 2],
                 grey[H // 2:, W // 2:]):
        assert part.std() > 4
    # no background showing through (seams between quads are covered)
    assert np.mean(np.all(img == (150, 155, 160), axis=2)) < 0.002


def test_imager_is_deterministic_per_key_and_adds_the_configured_noise() -> None:
    img = np.full((H, W, 3), 100, np.uint8)
    im = Imager(W, H, sensor_noise=3.0, seed=7)
    a, b, c = im.apply(img, 1.0, 5), im.apply(img, 1.0, 5), im.apply(img, 1.0, 6)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    assert a.astype(float).std() == pytest.approx(3.0, rel=0.15)
    assert a.mean() == pytest.approx(100, abs=0.5)
    bright = im.apply(img, 1.2, 5)
    assert bright.mean() == pytest.approx(120, abs=0.6)
    clean = Imager(W, H, sensor_noise=0.0, seed=7).apply(img, 0.5, 1)
    assert np.all(clean == 50)


def test_images_carry_the_pose() -> None:
    """Nearest-neighbour retrieval on tiny, brightness-normalised grey images finds the place:
    the frames hold enough structure to localize from (a CNN is trained on them later)."""
    import cv2

    from youbotloc import registry
    from youbotloc.clock import VirtualClock, s_to_ns
    from youbotloc.config import PluginSpec, default_config
    from youbotloc.registry import DeviceContext
    from youbotloc.sim.world import SIM_EPOCH_NS

    ctx = DeviceContext(default_config(), VirtualClock(SIM_EPOCH_NS))
    cam = registry.create("camera", PluginSpec("sim", {"scale": 0.125}), ctx)
    rng = np.random.default_rng(0)

    def data(ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        feats, poses = [], []
        for k, t in enumerate(ts):
            t_ns = SIM_EPOCH_NS + s_to_ns(float(t))
            g = cv2.cvtColor(cam.render_at(t_ns, k)[0], cv2.COLOR_BGR2GRAY).astype(np.float32)
            g = cv2.resize(g, (42, 24), interpolation=cv2.INTER_AREA).ravel()
            feats.append((g - g.mean()) / (g.std() + 1e-6))
            p = cam.world.base_pose(t_ns)
            poses.append((p.x, p.y, p.yaw))
        return np.array(feats), np.array(poses)

    x_train, p_train = data(rng.uniform(0, 1200, 900))
    x_test, p_test = data(rng.uniform(1200, 1500, 100))  # later on the route: other passes
    d = (x_test ** 2).sum(1)[:, None] - 2 * x_test @ x_train.T + (x_train ** 2).sum(1)[None]
    nn = d.argmin(axis=1)
    err = np.hypot(*(p_test[:, :2] - p_train[nn, :2]).T)
    yaw_err = np.abs(np.remainder(p_test[:, 2] - p_train[nn, 2] + np.pi, 2 * np.pi) - np.pi)
    chance = np.hypot(*(p_test[:, :2] - p_train[rng.integers(0, len(p_train), 100), :2]).T)
    assert np.median(err) < 0.3
    assert np.median(np.degrees(yaw_err)) < 5
    assert np.median(chance) > 2.5


_pt = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))


@settings(max_examples=200, deadline=None)
@given(st.lists(_pt, min_size=3, max_size=6))
def test_near_clipping_keeps_exactly_the_part_in_front(pts: list[tuple[float, float, float]]
                                                       ) -> None:
    poly = np.array(pts, dtype=float)
    out = _clip_near(poly, NEAR_M)
    if (poly[:, 2] >= NEAR_M).all():
        np.testing.assert_array_equal(out, poly)
    elif (poly[:, 2] < NEAR_M).all():
        assert len(out) == 0
    else:
        assert len(out) >= 2
        assert np.all(out[:, 2] >= NEAR_M - 1e-9)
        # every kept point lies on the polygon's boundary: a vertex or on an edge
        for p in out:
            on_edge = False
            for i in range(len(poly)):
                a, b = poly[i], poly[(i + 1) % len(poly)]
                ab = b - a
                t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
                on_edge |= bool(np.linalg.norm(a + t * ab - p) < 1e-6)
            assert on_edge
