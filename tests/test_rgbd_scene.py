"""The generated, not clean RGB-D sequence (tests/fakes/rgbd_scene.py) against its geometry.

Expected values come from independent computations: a per-pixel ray-plane intersection with the
scene's quads, OpenCV's own projection of world points through the lens model, the analytic
depth of a flat wall, the average of sharp frames over the exposure, and the poses read back
from the written ``groundtruth.txt``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.fakes.rgbd_scene import (
    R_BODY_CAM,
    TUM_FR1_DISTORTION,
    HandHeldPath,
    RgbdCamera,
    RgbdSequence,
    SensorModel,
    kitchen_scene,
    write_rgbd_sequence,
)
from youbotloc.dataset.format import Dataset, parse_block_pattern, time_block_split
from youbotloc.dataset.importer import import_dataset, read_matrix
from youbotloc.dataset.labels import read_tum_poses, rotation_from_quaternion
from youbotloc.sim.render import NEAR_M, raycast_reference
from youbotloc.sim.scene import PAD, Quad, Scene
from youbotloc.youbot.kinematics import matrix_to_rpy

W, H = 320, 240
PATTERN = "train:140,select:20,skip:10,test:30"
#: only the depth camera's placement (extrinsic, residual shift, later time) left on
MISREGISTERED = replace(SensorModel.clean(), depth_xyz_m=SensorModel().depth_xyz_m,
                        depth_rpy_deg=SensorModel().depth_rpy_deg,
                        residual_shift_px=SensorModel().residual_shift_px,
                        depth_offset_s=SensorModel().depth_offset_s,
                        depth_jitter_s=SensorModel().depth_jitter_s)


@pytest.fixture(scope="module")
def seq(tmp_path_factory: pytest.TempPathFactory) -> RgbdSequence:
    """One pattern cycle (200 frames) with every degradation at its default."""
    return write_rgbd_sequence(tmp_path_factory.mktemp("rgbd") / "noisy", 200, width=W,
                               height=H, seed=0)


def _ground_truth(root: Path) -> tuple[np.ndarray, np.ndarray]:
    """``groundtruth.txt`` read back: times (ns) and T_world_cam (n, 4, 4)."""
    t, xyz, q = read_tum_poses(root / "groundtruth.txt")
    m = np.tile(np.eye(4), (t.size, 1, 1))
    m[:, :3, :3] = rotation_from_quaternion(q)
    m[:, :3, 3] = xyz
    return t, m


def _read(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    assert img is not None, path
    return img


def _listed(root: Path, name: str) -> list[str]:
    """The file names of a TUM list (``rgb.txt``, ``depth.txt``), in order."""
    return [line.split()[1] for line in (root / name).read_text().splitlines()
            if not line.startswith("#")]


def _ray_cast(scene: Scene, k: tuple[float, float, float, float], t_world_cam: np.ndarray,
              u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth along the optical axis and quad index (-1: none) at pixels ``u, v``: every
    pixel's ray intersected with every quad's plane, the nearest hit inside the quad."""
    fx, fy, cx, cy = k
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=np.float64)], axis=1)
    d = d_cam @ t_world_cam[:3, :3].T
    c = t_world_cam[:3, 3]
    best = np.full(len(u), np.inf)
    idx = np.full(len(u), -1)
    for i, q in enumerate(scene.quads):
        n = np.cross(q.u, q.v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q.origin - c) @ n) / (d @ n)
        p = c + t[:, None] * d - q.origin
        a, b = p @ q.u / (q.u @ q.u), p @ q.v / (q.v @ q.v)
        hit = (t > NEAR_M) & (t < best) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        best[hit], idx[hit] = t[hit], i
    return np.where(idx >= 0, best, 0.0), idx  # t along d_cam, whose z is 1: t is the depth


def _interior(scene: Scene, k: tuple[float, float, float, float], t_wc: np.ndarray,
              u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth and quad at the pixels, and which of them lie 2 px inside one quad."""
    z, idx = _ray_cast(scene, k, t_wc, u, v)
    same = idx >= 0
    for du, dv in ((-2, 0), (2, 0), (0, -2), (0, 2)):
        same &= _ray_cast(scene, k, t_wc, u + du, v + dv)[1] == idx
    return z, idx, same


@pytest.mark.parametrize("kind", ["clean", "misregistered"])
def test_depth_is_the_geometry_of_the_depth_camera(tmp_path: Path, kind: str) -> None:
    sensor = SensorModel.clean() if kind == "clean" else MISREGISTERED
    s = write_rgbd_sequence(tmp_path / "seq", 5, width=W, height=H, fps=0.4, sensor=sensor)
    scene = kitchen_scene(0)
    _, gt = _ground_truth(s.root)
    np.testing.assert_allclose(gt, s.t_world_cam, atol=1e-6)
    files = _listed(s.root, "depth.txt")
    rng = np.random.default_rng(7)
    fx, fy, cx, cy = s.intrinsics
    k_depth = (fx, fy, cx + s.residual_shift_px[0], cy + s.residual_shift_px[1])
    on_furniture = 0
    for i in range(5):
        # the depth camera: the colour camera's true pose, the extrinsic, up to 14 ms of motion
        rel = np.linalg.inv(gt[i]) @ s.t_world_depth[i]
        assert np.abs(rel[:3, 3] - s.t_color_depth[:3, 3]).max() < 0.012
        dep = _read(s.root / files[i])
        assert dep.dtype == np.uint16 and dep.shape == (H, W)
        u = rng.integers(2, W - 2, 400).astype(np.float64)
        v = rng.integers(2, H - 2, 400).astype(np.float64)
        z, idx, inner = _interior(scene, k_depth, s.t_world_depth[i], u, v)
        got = dep[v.astype(int), u.astype(int)] * s.depth_scale_m
        assert inner.sum() > 300
        np.testing.assert_allclose(got[inner], z[inner], atol=1.01e-4)  # 0.2 mm steps
        on_furniture += int(np.sum([not scene.quads[j].shell for j in idx[inner]]))
        if kind == "misregistered":
            # taken at the time depth.txt says, 4 +- 10 ms after the colour frame
            dt_s = (s.t_depth_ns[i] - s.t_rgb_ns[i]) / 1e9
            assert -0.006 <= dt_s <= 0.014
            tau = (float(files[i].split("/")[-1][:-4]) - s.t_rgb_ns[0] / 1e9)
            np.testing.assert_allclose(HandHeldPath().poses(np.array([tau]))[0]
                                       @ s.t_color_depth, s.t_world_depth[i], atol=2e-6)
            # the depth is not the colour camera's: cast from there it is off
            zc, _ = _ray_cast(scene, s.intrinsics, gt[i], u, v)
            assert np.mean(np.abs(zc - got) > 2e-3) > 0.3
    assert on_furniture > 20  # some samples hit the boxes, in front of the walls


def test_colour_frames_show_the_scene_the_depth_measures() -> None:
    """The renderer draws furniture in painter's order; with the added furniture it must still
    agree with a per-pixel ray cast (which the depth is checked against) along the path."""
    scene = kitchen_scene(0)
    cam = RgbdCamera(scene, 160, 120, SensorModel.clean())
    for t_wc in HandHeldPath().poses(np.arange(0.0, 12.0, 1.5)):
        fast = cam.color(t_wc).astype(int)
        ref = raycast_reference(scene, cam.renderer.intrinsics, t_wc).astype(int)
        diff = np.abs(fast - ref).max(axis=2)
        assert np.mean(diff > 60) < 0.03


def test_sensor_defaults_and_the_written_calibration(seq: RgbdSequence) -> None:
    assert seq.intrinsics == pytest.approx((258.65, 258.25, 159.05, 127.4))
    assert seq.distortion == TUM_FR1_DISTORTION
    assert seq.residual_shift_px == pytest.approx((0.75, 0.25))
    t = seq.t_color_depth
    np.testing.assert_allclose(t[:3, 3], (0.025, 0.0, 0.0))
    angle = math.degrees(math.acos((np.trace(t[:3, :3]) - 1) / 2))
    assert 0.2 < angle < 0.5
    np.testing.assert_allclose(read_matrix(seq.extrinsic_path), t, atol=1e-12)
    assert seq.depth_scale_m == pytest.approx(1 / 5000)
    assert seq.intrinsics_arg == "258.65 258.25 159.05 127.4"
    assert seq.distortion_arg == "0.2624 -0.9531 -0.0054 0.0026 1.1633"


def _marker_scene() -> tuple[Scene, np.ndarray]:
    """The kitchen with 12 cm magenta squares on the walls, 2 mm off them, above the
    furniture; and their centres."""
    base = kitchen_scene(0)
    (x0, x1), (y0, y1) = base.x_range, base.y_range
    s, eps, top = 0.12, 0.002, 2.2
    tex = np.zeros((8 + 2 * PAD, 8 + 2 * PAD, 3), np.uint8)
    tex[:] = (255, 0, 255)
    quads, centres = [], []
    for x in (0.5, 1.5, 2.5, 3.5, 4.5, 5.5):
        for y, ux in ((y1 - eps, s), (y0 + eps, -s)):  # u runs left to right seen from inside
            quads.append(Quad(np.array([x, y, top + s]), np.array([ux, 0.0, 0.0]),
                              np.array([0.0, 0.0, -s]), tex, True, "marker"))
    for y in (-1.5, -0.5, 0.5, 1.5):
        for x, uy in ((x1 - eps, -s), (x0 + eps, s)):
            quads.append(Quad(np.array([x, y, top + s]), np.array([0.0, uy, 0.0]),
                              np.array([0.0, 0.0, -s]), tex, True, "marker"))
    for q in quads:
        centres.append(q.origin + (q.u + q.v) / 2)
    scene = Scene(quads=base.quads + tuple(quads), x_range=base.x_range, y_range=base.y_range,
                  height=base.height, light_x=base.light_x)
    return scene, np.array(centres)


def test_ground_truth_reprojects_wall_markers_through_the_lens(tmp_path: Path) -> None:
    scene, centres = _marker_scene()
    sensor = replace(SensorModel.clean(), distortion=TUM_FR1_DISTORTION)
    s = write_rgbd_sequence(tmp_path / "seq", 24, width=W, height=H, fps=2.0, sensor=sensor,
                            scene=scene)
    _, gt = _ground_truth(s.root)
    fx, fy, cx, cy = s.intrinsics
    km = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    files = _listed(s.root, "rgb.txt")
    errs, lens_px = [], []
    for i, f in enumerate(files):
        img = _read(s.root / f, cv2.IMREAD_COLOR).astype(int)
        t_cw = np.linalg.inv(gt[i])
        pc = centres @ t_cw[:3, :3].T + t_cw[:3, 3]
        rvec, _ = cv2.Rodrigues(t_cw[:3, :3])
        uv, _ = cv2.projectPoints(centres, rvec, t_cw[:3, 3], km, np.array(s.distortion))
        pin, _ = cv2.projectPoints(centres, rvec, t_cw[:3, 3], km, np.zeros(5))
        # magenta-ness: high blue and red, low green (the walls are about grey)
        pink = np.clip(np.minimum(img[..., 0], img[..., 2]) - img[..., 1], 0, None)
        core = cv2.dilate((pink > 120).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        for (u, v), (pu, pv), z in zip(uv[:, 0], pin[:, 0], pc[:, 2]):
            if z < 0.5 or not (14 <= u < W - 14 and 14 <= v < H - 14):
                continue
            r0, c0 = int(round(v)), int(round(u))
            win = np.s_[r0 - 12:r0 + 13, c0 - 12:c0 + 13]
            wgt = np.where(core[win], pink[win], 0).astype(float)
            if (pink[win] > 120).sum() < 6 or wgt[[0, -1]].any() or wgt[:, [0, -1]].any():
                continue  # hidden, or not wholly in the window
            ys, xs = np.mgrid[r0 - 12:r0 + 13, c0 - 12:c0 + 13]
            cu, cv_ = (xs * wgt).sum() / wgt.sum(), (ys * wgt).sum() / wgt.sum()
            errs.append(math.hypot(cu - u, cv_ - v))
            lens_px.append(math.hypot(u - pu, v - pv))
    assert len(errs) >= 10
    # the renderer itself draws a marker within about half a pixel of where it belongs
    assert max(errs) < 0.75 and float(np.mean(errs)) < 0.35, sorted(errs)
    assert max(lens_px) > 3.0  # where the lens moves them by pixels, they sit where it says


def _wall_scene() -> Scene:
    tex = np.full((8 + 2 * PAD, 8 + 2 * PAD, 3), 128, np.uint8)
    wall = Quad(np.array([10.0, 20.0, 20.0]), np.array([0.0, -40.0, 0.0]),
                np.array([0.0, 0.0, -40.0]), tex, True, "wall")  # the plane x = 10, facing -x
    return Scene(quads=(wall,), x_range=(-20.0, 10.0), y_range=(-20.0, 20.0), height=40.0,
                 light_x=(0.0,))


def test_depth_noise_grows_with_distance_squared_on_a_flat_wall() -> None:
    cam = RgbdCamera(_wall_scene(), 160, 120, SensorModel())
    quiet = RgbdCamera(_wall_scene(), 160, 120, replace(SensorModel(), depth_noise=0.0))
    fx, fy, cx, cy = cam.k
    sx, sy = cam.shift_px
    u, v = np.meshgrid(np.arange(160.0), np.arange(120.0))
    for z0 in (0.4, 1.0, 2.0, 3.0, 4.0, 5.0):
        t_wc = np.eye(4)
        t_wc[:3, :3] = R_BODY_CAM  # looking along +x
        t_wc[:3, 3] = (10.0 - z0, 0.3, 1.0)
        t_wd = t_wc @ cam.t_color_depth
        # the wall's depth seen from the depth camera, pixel by pixel
        ray = np.stack([(u - cx - sx) / fx, (v - cy - sy) / fy, np.ones_like(u)], axis=-1)
        want = (10.0 - t_wd[0, 3]) / (ray @ t_wd[:3, :3].T)[..., 0]
        for c, spread in ((cam, 1.4e-3 * z0 ** 2), (quiet, 0.0)):
            got = c.depth_png(c.depth_metres(t_wd), key=int(z0 * 10)) / 5000.0
            if not 0.5 <= z0 <= 4.5:
                assert not got.any()  # out of the sensor's range: no depth
                continue
            ok = got > 0
            assert 0.990 < ok.mean() < 0.999  # only the random dropouts
            err = got[ok] - want[ok]
            if spread == 0.0:
                assert np.abs(err).max() <= 1.1e-4  # quantised to 0.2 mm (plus float32 rounding)
            else:
                assert np.std(err) == pytest.approx(spread, rel=0.05)
                assert abs(np.mean(err)) < spread / 10


def test_holes_lie_at_depth_edges_plus_random_dropouts(seq: RgbdSequence) -> None:
    cam = RgbdCamera(kitchen_scene(0), W, H, SensorModel())
    files = _listed(seq.root, "depth.txt")
    r = 1  # 2 px at 640 wide
    near_strong, stray, n_edge = [], [], 0
    for i in range(0, 200, 20):
        z = cam.depth_metres(seq.t_world_depth[i])
        got = _read(seq.root / files[i])
        inr = (z > 0.5) & (z < 4.5)
        hole = (got == 0) & inr

        def jumps(rel: float, grow: int, z: np.ndarray = z) -> np.ndarray:
            big = np.zeros(z.shape, np.uint8)
            for a, b, sl_a, sl_b in ((z[:, 1:], z[:, :-1], np.s_[:, 1:], np.s_[:, :-1]),
                                     (z[1:], z[:-1], np.s_[1:], np.s_[:-1])):
                j = np.abs(a - b) > rel * np.minimum(a, b)
                big[sl_a] |= j
                big[sl_b] |= j
            return cv2.dilate(big, np.ones((2 * grow + 1,) * 2, np.uint8)) > 0

        strong = jumps(0.2, r)
        n_edge += int(strong.sum())
        near_strong.append(hole[strong].mean() if strong.any() else 1.0)
        calm = ~jumps(0.03, r + 1) & inr
        stray.append(hole[calm].mean())
    assert n_edge > 1000  # the views do have depth edges
    assert min(near_strong) == 1.0  # every pixel at a depth edge is a hole
    assert 0.003 < float(np.mean(stray)) < 0.008  # elsewhere 0.5 % drop out at random


class _Still:
    """A camera on a tripod."""

    def __init__(self, t_world_cam: np.ndarray) -> None:
        self.t = t_world_cam

    def poses(self, t_s: np.ndarray) -> np.ndarray:
        return np.repeat(self.t[None], np.atleast_1d(t_s).size, axis=0)


def test_exposure_steps_show_in_mean_brightness(tmp_path: Path) -> None:
    pose = HandHeldPath().poses(np.array([2.0]))[0]
    s = write_rgbd_sequence(tmp_path / "still", 150, width=160, height=120, path=_Still(pose))
    # gain: constant blocks of 20 to 90 frames with short ramps, within 0.65 .. 1.35
    steps = np.flatnonzero(np.abs(np.diff(s.gain)) > 1e-12)
    assert 2 <= len(steps) <= 3 * 8
    assert s.gain.min() >= 0.65 and s.gain.max() <= 1.35 and np.ptp(s.gain) > 0.25
    assert np.all((s.gamma >= 0.9) & (s.gamma <= 1.1))
    assert np.abs(s.blur_px).max() < 1e-9  # standing still: no blur
    sharp = RgbdCamera(kitchen_scene(0), 160, 120,
                       replace(SensorModel(), sensor_noise=0.0)).color(pose) / 255.0
    files = _listed(s.root, "rgb.txt")
    means = np.array([_read(s.root / f, cv2.IMREAD_COLOR).mean() for f in files])
    want = np.array([np.clip(g * 255.0 * sharp ** y, 0, 255).mean()
                     for g, y in zip(s.gain, s.gamma)])
    assert np.abs(means - want).max() < 1.0
    assert np.ptp(means) > 30


def test_motion_blur_is_the_average_over_the_exposure(seq: RgbdSequence) -> None:
    i = int(np.argmax(np.hypot(*seq.blur_px.T)))
    assert np.hypot(*seq.blur_px[i]) > 2.0
    cam = RgbdCamera(kitchen_scene(0), W, H,
                     replace(SensorModel.clean(), distortion=TUM_FR1_DISTORTION))
    path, t = HandHeldPath(), i / 30.0
    half = SensorModel().exposure_s / 2
    sub = path.poses(t + np.linspace(-half, half, 9))
    ref = np.mean([cam.color(p).astype(float) for p in sub], axis=0)
    sharp = cam.color(path.poses(np.array([t]))[0]).astype(float)
    blurred = cam.color(path.poses(np.array([t]))[0], blur_px=seq.blur_px[i]).astype(float)
    assert np.abs(blurred - ref).mean() < 0.6 * np.abs(sharp - ref).mean()


def _body_rpy_deg(t_world_cam: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    out = []
    for t in t_world_cam:
        m[:3, :3] = t[:3, :3] @ R_BODY_CAM.T
        out.append(matrix_to_rpy(m))
    return np.degrees(np.array(out))


def test_hand_held_path_tilts_rolls_and_comes_back() -> None:
    t = np.arange(1000) / 30.0
    p = HandHeldPath().poses(t)
    np.testing.assert_array_equal(p, HandHeldPath().poses(t))
    assert np.abs(HandHeldPath(seed=1).poses(t)[:, :3, 3] - p[:, :3, 3]).max() > 0.05
    rpy = _body_rpy_deg(p)
    assert np.abs(rpy[:, 0]).max() <= 10 and np.abs(rpy[:, 0]).max() > 7  # roll
    assert np.abs(rpy[:, 1]).max() <= 15 and np.abs(rpy[:, 1]).max() > 11  # pitch
    heading = np.unwrap(np.radians(rpy[:, 2]))
    assert heading[-1] - heading[0] > 4 * math.pi  # the yaw goes round, loop after loop
    pos = p[:, :3, 3]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    turn = np.degrees(np.arccos(np.clip(
        (np.einsum("nij,nij->n", p[1:, :3, :3], p[:-1, :3, :3]) - 1) / 2, -1, 1)))
    assert step.max() < 0.03 and turn.max() < 3.0  # smooth at 30 fps
    lo, hi = pos[:, :2].min(axis=0), pos[:, :2].max(axis=0)
    room = kitchen_scene(0)
    assert room.contains(lo[0], lo[1], margin=1.0) and room.contains(hi[0], hi[1], margin=1.0)
    # every test frame of the time-block split has a train frame close by, in a similar view
    split = time_block_split((t * 1e9).astype(np.int64), parse_block_pattern(PATTERN))
    tr, te = np.asarray(split.train), np.asarray(split.test)
    d = np.linalg.norm(pos[te][:, None] - pos[tr][None], axis=2)
    ang = np.degrees(np.arccos(np.clip(p[te, :3, 2] @ p[tr, :3, 2].T, -1, 1)))
    assert np.all(np.min(np.where(ang < 15, d, np.inf), axis=1) < 0.3)


def test_the_sequence_imports_with_labels_from_its_truth(seq: RgbdSequence,
                                                         tmp_path: Path) -> None:
    s = import_dataset(tmp_path / "ds", tum_rgbd=seq.root, intrinsics=seq.intrinsics,
                       split_pattern=PATTERN, plot=False)
    assert (s.total, s.kept) == (200, 200) and s.depth["with_depth"] == 200
    d = Dataset.open(tmp_path / "ds")
    lab = d.labels
    truth = seq.t_world_cam
    np.testing.assert_array_equal(lab["t_ns"], seq.t_rgb_ns)
    np.testing.assert_allclose(lab["x_m"], truth[:, 0, 3], atol=1e-6)
    np.testing.assert_allclose(lab["y_m"], truth[:, 1, 3], atol=1e-6)
    yaw = np.degrees(np.arctan2(truth[:, 1, 2], truth[:, 0, 2]))
    assert np.abs((lab["yaw_deg"] - yaw + 180) % 360 - 180).max() < 1e-4
    files = _listed(seq.root, "depth.txt")
    for i in (0, 77, 199):
        g = d.geometry(i)
        assert g.t_map_cam is not None
        np.testing.assert_allclose(g.t_map_cam, truth[i], atol=1e-6)
        assert (d.root / g.depth).read_bytes() == (seq.root / files[i]).read_bytes()
    assert d.intrinsics == pytest.approx(seq.intrinsics)
    assert d.depth_scale_m == pytest.approx(seq.depth_scale_m)
    tb = d.split("time_block")
    assert (len(tb.train), len(tb.select), len(tb.test)) == (140, 20, 30)


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    a = write_rgbd_sequence(tmp_path / "a", 3, width=64, height=48, seed=5)
    b = write_rgbd_sequence(tmp_path / "b", 3, width=64, height=48, seed=5)
    c = write_rgbd_sequence(tmp_path / "c", 3, width=64, height=48, seed=6)
    names = sorted(p.relative_to(a.root) for p in a.root.rglob("*") if p.is_file())
    assert len(names) == 3 + 3 + 4  # frames, depth, three lists and the extrinsic
    for n in names:
        assert (a.root / n).read_bytes() == (b.root / n).read_bytes(), n
    assert (a.root / "groundtruth.txt").read_bytes() != (c.root / "groundtruth.txt").read_bytes()
