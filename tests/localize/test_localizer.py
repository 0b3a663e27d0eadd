"""The localizer on synthetic maps: exact fixes, every rejection reason that matters, priors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.localize import synth
from youbotloc.geometry import camera_planar
from youbotloc.localize.api import REJECT_REASONS
from youbotloc.localize.config import LocalizerConfig
from youbotloc.localize.errors import MapError
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.types import Pose2D

PLACES = [(1.0, 0.0, 0.0), (5.0, 0.0, 0.0), (9.0, 0.0, math.pi)]


def _place_points(rng: np.random.Generator, x: float, y: float, yaw: float) -> np.ndarray:
    pts = synth.random_points(rng, 900, (0.0, 0.0))
    c, s = math.cos(yaw), math.sin(yaw)
    xy = pts[:, :2] @ np.array([[c, s], [-s, c]]) + (x, y)
    return np.column_stack([xy, pts[:, 2]])


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    rng = np.random.default_rng(0)
    kfs = []
    pts_all, desc_all = [], []
    for n, (x, y, yaw) in enumerate(PLACES):
        pts = _place_points(rng, x, y, yaw)
        desc = synth.descriptors(rng, len(pts))
        kfs.append((synth.camera(x, y, yaw), pts, desc, n))
        pts_all.append(pts)
        desc_all.append(desc)
    path = tmp_path_factory.mktemp("map") / "synthetic.npz"
    sha = synth.write_map(path, kfs)
    return {"path": path, "sha": sha, "pts": pts_all, "desc": desc_all}


def _query(world: dict, place: int, t_map_cam: np.ndarray, *, bits: int = 12,
           seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    uv, ok = synth.project(t_map_cam, world["pts"][place])
    desc = synth.flip_bits(rng, world["desc"][place][ok], bits)
    return uv[ok], desc


def test_exact_fix_and_its_reported_numbers(world: dict) -> None:
    loc = MapLocalizer.open(world["path"], expect_sha256=world["sha"])
    truth = synth.camera(5.15, 0.08, 0.05)   # 15 cm and 3 degrees from keyframe 1
    xy, desc = _query(world, 1, truth)
    fix = loc.localize_features(xy, desc, synth.gmap(1))
    assert fix.accepted, fix.reason
    assert fix.reason is None and fix.keyframe == 1
    want = camera_planar(truth)
    assert fix.pose is not None and fix.t_map_cam is not None and fix.cov is not None
    assert math.hypot(fix.pose.x - want.x, fix.pose.y - want.y) < 1e-3      # sub-millimetre
    assert abs(math.degrees(fix.pose.yaw - want.yaw)) < 0.01
    assert np.linalg.norm(fix.t_map_cam[:3, 3] - truth[:3, 3]) < 1e-3
    assert fix.inliers > 500 and fix.matches >= fix.inliers and fix.reproj_px < 0.01
    assert fix.candidates >= 1 and fix.compute_ms > 0
    assert fix.cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(fix.cov) >= 0)
    assert loc.label_frame == "camera" and loc.image_size == (synth.W, synth.H)


def test_blank_wall_and_three_matches_are_rejected(world: dict) -> None:
    loc = MapLocalizer.open(world["path"])
    wall = np.full((synth.H, synth.W, 3), 128, np.uint8)
    fix = loc.localize(wall)
    assert not fix.accepted and fix.reason == "too_few_matches" and fix.pose is None
    xy, desc = _query(world, 1, synth.camera(5.0, 0.0, 0.0))
    fix = loc.localize_features(xy[:3], desc[:3], synth.gmap(1))
    assert fix.reason == "too_few_matches" and fix.pose is None and fix.cov is None


def test_look_alike_places_are_ambiguous(tmp_path: Path) -> None:
    """Two places with the same points relative to their keyframes and the same descriptors
    (a repeated poster): both verify with equal support, so the frame is rejected."""
    rng = np.random.default_rng(3)
    pts = _place_points(rng, 1.0, 0.0, 0.0)
    desc = synth.descriptors(rng, len(pts))
    twin = pts + (6.0, 0.0, 0.0)
    path = tmp_path / "twins.npz"
    synth.write_map(path, [(synth.camera(1.0, 0.0, 0.0), pts, desc, 7),
                           (synth.camera(7.0, 0.0, 0.0), twin, desc, 7)])
    loc = MapLocalizer.open(path)
    uv, ok = synth.project(synth.camera(1.1, 0.0, 0.02), pts)
    fix = loc.localize_features(uv[ok], desc[ok], synth.gmap(7))
    assert not fix.accepted and fix.reason == "ambiguous" and fix.pose is None
    assert fix.candidates == 2
    # the prior picks the right one of the twins
    fix = loc.localize_features(uv[ok], desc[ok], synth.gmap(7), prior=Pose2D(1.0, 0.0, 0.0))
    assert fix.accepted and fix.pose is not None and abs(fix.pose.x - 1.1) < 1e-3


def test_prior_gates_retrieval_and_acceptance(world: dict) -> None:
    loc = MapLocalizer.open(world["path"])
    truth = synth.camera(5.0, 0.0, 0.0)
    xy, desc = _query(world, 1, truth)
    g = synth.gmap(1)
    far = loc.localize_features(xy, desc, g, prior=Pose2D(20.0, 0.0, 0.0))
    assert far.reason == "no_candidates"
    tight = np.diag([0.05 ** 2, 0.05 ** 2, math.radians(2) ** 2])
    off = loc.localize_features(xy, desc, g, prior=Pose2D(5.25, 0.0, 0.0), prior_cov=tight)
    assert off.reason == "far_from_prior" and off.pose is None
    near = loc.localize_features(xy, desc, g, prior=Pose2D(5.02, 0.0, 0.0), prior_cov=tight)
    assert near.accepted
    loose = loc.localize_features(xy, desc, g, prior=Pose2D(5.8, 0.0, 0.0))  # 1 m gate
    assert loose.accepted


def test_wrong_matches_are_rejected_by_inlier_share(world: dict) -> None:
    """Query descriptors of place 1 at pixels that belong to nothing: matches, no geometry."""
    loc = MapLocalizer.open(world["path"], config=LocalizerConfig(min_inliers=60))
    xy, desc = _query(world, 1, synth.camera(5.0, 0.0, 0.0))
    rng = np.random.default_rng(9)
    shuffled = xy[rng.permutation(len(xy))]
    fix = loc.localize_features(shuffled, desc, synth.gmap(1))
    assert not fix.accepted and fix.reason in ("too_few_inliers", "low_inlier_share")
    assert fix.reason in REJECT_REASONS


def test_wrong_image_size_and_bad_descriptors_are_refused(world: dict) -> None:
    loc = MapLocalizer.open(world["path"])
    with pytest.raises(MapError, match="672x376"):
        loc.localize(np.zeros((188, 336, 3), np.uint8))
    with pytest.raises(MapError, match="descriptors"):
        loc.localize_features(np.zeros((5, 2)), np.zeros((5, 128), np.float32), synth.gmap(0))


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="ratio"):
        LocalizerConfig(ratio=1.5)
    with pytest.raises(ValueError, match="ransac_method"):
        LocalizerConfig(ransac_method="lmeds")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        LocalizerConfig(max_reproj_px=float("nan"))


def test_matches_bunched_on_one_poster_are_degenerate(tmp_path: Path) -> None:
    """300 good matches, all on a 0.3 m poster 3 m ahead: the inliers cover 1 or 2 of the 40
    image cells, so the fix is refused (a repeated poster elsewhere would verify as well)."""
    rng = np.random.default_rng(4)
    n = 300
    pts = np.column_stack([np.full(n, 3.0), rng.uniform(-0.15, 0.15, n),
                           rng.uniform(0.25, 0.55, n)])
    desc = synth.descriptors(rng, n)
    path = tmp_path / "poster.npz"
    synth.write_map(path, [(synth.camera(0.0, 0.0, 0.0), pts, desc, 2)])
    loc = MapLocalizer.open(path)
    uv, ok = synth.project(synth.camera(0.05, 0.0, 0.0), pts)
    fix = loc.localize_features(uv[ok], desc[ok], synth.gmap(2))
    assert fix.reason == "degenerate" and fix.inliers > 250 and fix.pose is None


def test_local_map_gathers_a_view_between_two_keyframes(tmp_path: Path) -> None:
    """Keyframes 0.4 m apart (one place) each hold 50 of the 100 points the query sees: one
    keyframe alone gives 50 inliers (< 60), the local map around its pose gives all 100."""
    rng = np.random.default_rng(5)
    truth = synth.camera(0.2, 0.03, 0.02)
    cams = (synth.camera(0.0, 0.0, 0.0), synth.camera(0.4, 0.0, 0.0), truth)
    pts = synth.random_points(rng, 400, (0.0, 0.0))
    seen = np.all([synth.project(t, pts)[1] for t in cams], axis=0)
    pts = pts[seen][:100]
    desc = synth.descriptors(rng, len(pts))
    path = tmp_path / "two.npz"
    synth.write_map(path, [(cams[0], pts[:50], desc[:50], 3), (cams[1], pts[50:], desc[50:], 4)])
    uv, ok = synth.project(truth, pts)
    assert len(pts) == 100 and ok.all()
    alone = MapLocalizer.open(path, config=LocalizerConfig(local_map_below=0))
    fix = alone.localize_features(uv, desc, synth.gmap(3))
    assert fix.reason == "too_few_inliers" and fix.inliers == 50 and fix.candidates == 1
    fix = MapLocalizer.open(path).localize_features(uv, desc, synth.gmap(3))
    assert fix.accepted, fix.reason
    assert fix.inliers == 100 and fix.matches == 100 and fix.keyframe == 0
    assert fix.pose is not None
    assert math.hypot(fix.pose.x - 0.2, fix.pose.y - 0.03) < 1e-3
    assert abs(fix.pose.yaw - 0.02) < 1e-4
    # a neighbour beyond local_map_m is not part of the local map
    far = MapLocalizer.open(path, config=LocalizerConfig(local_map_m=0.1))
    assert far.localize_features(uv, desc, synth.gmap(3)).reason == "too_few_inliers"


def test_keypoints_of_a_distorted_lens_are_undistorted(world: dict, tmp_path: Path) -> None:
    """The query's pixels come through a lens with TUM fr1-like radial distortion (OpenCV's
    own projection, the independent model): the map undistorts them and fixes the pose as
    exactly as a pinhole query; taken as pinhole pixels they give no usable fix."""
    import cv2
    dist = np.array([0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    rng = np.random.default_rng(0)
    pts = _place_points(rng, 5.0, 0.0, 0.0)
    desc = synth.descriptors(rng, len(pts))
    path = tmp_path / "lens.npz"
    synth.write_map(path, [(synth.camera(5.0, 0.0, 0.0), pts, desc, 1)],
                    distortion=dist.tolist())
    truth = synth.camera(5.1, 0.05, 0.03)
    uv, ok = synth.project(truth, pts)
    t_cm = np.linalg.inv(truth)
    rvec, _ = cv2.Rodrigues(t_cm[:3, :3])
    raw, _ = cv2.projectPoints(pts[ok], rvec, t_cm[:3, 3], synth.K, dist)
    raw = raw.reshape(-1, 2).astype(np.float32)
    assert np.abs(raw - uv[ok]).max() > 5  # the lens moves the border pixels a lot
    loc = MapLocalizer.open(path, config=LocalizerConfig(min_places=1))
    assert loc.distortion is not None
    fix = loc.localize_features(raw, desc[ok], synth.gmap(1))
    want = camera_planar(truth)
    assert fix.accepted and fix.pose is not None
    assert math.hypot(fix.pose.x - want.x, fix.pose.y - want.y) < 1e-3
    plain_path = tmp_path / "pinhole.npz"
    synth.write_map(plain_path, [(synth.camera(5.0, 0.0, 0.0), pts, desc, 1)])
    plain = MapLocalizer.open(plain_path).localize_features(raw, desc[ok], synth.gmap(1))
    assert not plain.accepted or plain.pose is None or math.hypot(
        plain.pose.x - want.x, plain.pose.y - want.y) > 5e-3


def test_calibrated_gates_are_used_unless_the_config_sets_them(world: dict,
                                                               tmp_path: Path) -> None:
    from youbotloc.config.localize import Gates
    from youbotloc.config.parse import to_plain
    rng = np.random.default_rng(0)
    pts = _place_points(rng, 5.0, 0.0, 0.0)
    desc = synth.descriptors(rng, len(pts))
    gates = Gates(min_inliers=2000, early_exit_inliers=2000)  # nothing reaches it
    path = tmp_path / "cal.npz"
    synth.write_map(path, [(synth.camera(5.0, 0.0, 0.0), pts, desc, 1)],
                    calibration={"status": "calibrated", "gates": to_plain(gates),
                                 "fallback": {"retrieval": {"rows": 5, "mean_m": 0.2,
                                                            "cov": (np.eye(3) * 0.04).tolist()}}})
    uv, ok = synth.project(synth.camera(5.1, 0.0, 0.0), pts)
    loc = MapLocalizer.open(path)
    assert loc.calibrated and loc.gates.min_inliers == 2000
    fix = loc.localize_features(uv[ok], desc[ok], synth.gmap(1))
    assert not fix.accepted and fix.reason == "too_few_inliers" and fix.pose is None
    # a pose for every frame: the best-verified keyframe's, with its measured covariance
    assert fix.fallback_source == "retrieval" and fix.fallback is not None
    assert (fix.fallback.x, fix.fallback.y) == pytest.approx((5.0, 0.0), abs=1e-9)
    assert fix.fallback_cov is not None and fix.fallback_cov[0, 0] == pytest.approx(0.04)
    assert fix.places and fix.places[fix.chosen].inliers > 500
    over = MapLocalizer.open(path, config=LocalizerConfig(min_inliers=60))
    assert over.gates.min_inliers == 60 and over.gates.early_exit_inliers == 2000
    assert over.localize_features(uv[ok], desc[ok], synth.gmap(1)).accepted
    none = MapLocalizer.open(path, config=LocalizerConfig(fallback="none"))
    assert none.localize_features(uv[ok], desc[ok], synth.gmap(1)).fallback is None
