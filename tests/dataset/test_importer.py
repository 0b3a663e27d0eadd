"""dataset import: every input kind, association, projection, depth, intrinsics, errors.

Expected poses come from the trajectory the frames were rendered from (and hand-built
rotations), never from the importer."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fakes.pose_images import (
    R_SRC_ROOM_UP_MINUS_Y,
    Room,
    quaternion_xyzw,
    shuttle,
    write_tum_rgbd,
)
from youbotloc.cli import main
from youbotloc.dataset import format as dfmt
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.importer import (
    _six_dof_poses,
    associate,
    import_dataset,
    parse_gravity,
    parse_intrinsics,
    parse_up,
    read_matrix,
    stem_time_ns,
)
from youbotloc.errors import DatasetError, UsageError
from youbotloc.geometry import gravity_alignment

W, H = 48, 36
PAT = "train:10,skip:1,select:4,skip:1,test:6"


def _yaw_diff_deg(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def traj() -> np.ndarray:
    return shuttle(44, fps=10.0, seed=3)


@pytest.fixture(scope="module")
def tum(tmp_path_factory: pytest.TempPathFactory, traj: np.ndarray) -> Path:
    return write_tum_rgbd(tmp_path_factory.mktemp("tum") / "seq", traj, width=W, height=H,
                          r_src_room=R_SRC_ROOM_UP_MINUS_Y)


def test_tum_rgbd_layout_with_an_up_axis(tum: Path, traj: np.ndarray, tmp_path: Path) -> None:
    # drop the ground truth of frames 10..14 (a gap) and the depth of frame 3
    gt = (tum / "groundtruth.txt").read_text().splitlines()
    cut = tmp_path / "seq"
    import shutil
    shutil.copytree(tum, cut)
    (cut / "groundtruth.txt").write_text("\n".join(gt[:11] + gt[16:]) + "\n")
    dl = (cut / "depth.txt").read_text().splitlines()
    (cut / "depth.txt").write_text("\n".join(dl[:4] + dl[5:]) + "\n")
    s = import_dataset(tmp_path / "ds", tum_rgbd=cut, up=parse_up("-y"), split_pattern=PAT,
                       intrinsics=Room().intrinsics(W, H), plot=False)
    assert (s.total, s.kept) == (44, 39) and s.rejected["no_pose"] == 5
    assert s.depth == {"with_depth": 38, "without_depth": 1, "depth_unreadable": 0,
                       "depth_not_16bit": 0, "depth_size_mismatch": 0}
    d = Dataset.open(tmp_path / "ds")
    keep = [i for i in range(44) if not 10 <= i < 15]
    lab = d.labels
    np.testing.assert_allclose(lab["x_m"], traj[keep, 1], atol=1e-5)
    np.testing.assert_allclose(lab["y_m"], traj[keep, 2], atol=1e-5)
    assert _yaw_diff_deg(lab["yaw_deg"], np.degrees(traj[keep, 3])).max() < 1e-3
    # frame times: rgb.txt stamps in ns on the source clock
    assert lab["t_ns"][0] == round((1305031102.0 + traj[0, 0]) * 1e9)
    # T_map_cam: the room pose of the camera (the source world turned back to z up)
    g = d.geometry(7)
    assert g.t_map_cam is not None
    np.testing.assert_allclose(g.t_map_cam, Room().t_world_cam(*traj[keep[7], 1:]), atol=1e-6)
    # depth: the byte-identical file (TUM scale), or none where the list lacks it
    assert d.depth_scale_m == pytest.approx(1 / 5000)
    assert d.geometry(3).depth == ""
    src = cut / dl[5].split()[1]  # frame 4's depth (dl[0] is the comment)
    assert (d.root / d.geometry(4).depth).read_bytes() == src.read_bytes()
    dep = cv2.imread(str(d.root / d.geometry(4).depth), cv2.IMREAD_UNCHANGED)
    x4, y4, yaw4 = traj[4, 1:4]
    want = Room().depth(x4, y4, yaw4, W, H)
    assert dep is not None and dep.dtype == np.uint16 and d.depth_scale_m is not None
    assert np.nanmax(np.abs(dep * d.depth_scale_m - want)[np.isfinite(want)]) < 2e-4
    # frames are linked or copied byte for byte
    assert d.image_path(0).read_bytes() == (cut / "rgb" / d.image_path(0).name).read_bytes()
    m = d.manifest
    assert m["label_frame"] == "camera" and m["source"]["format"] == "tum_rgbd"
    assert m["projection"]["up_source"] == [0.0, -1.0, 0.0]
    assert m["projection"]["pose_convention"] == "camera-to-world"
    assert d.intrinsics == pytest.approx(Room().intrinsics(W, H))
    tb = d.split("time_block")
    assert len(tb.train) and len(tb.select) and len(tb.test)


def test_association_is_greedy_and_one_to_one() -> None:
    # pairs (10, 11) and (13, 14) differ by 1; 13-11 (2) loses because 11 is taken
    assert associate(np.array([0, 10, 13]), np.array([11, 14]), 5).tolist() == [-1, 0, 1]
    # 13 is nearer to 12 than 10 is: 10 gets nothing although 12 is within reach
    assert associate(np.array([10, 13]), np.array([12]), 5).tolist() == [-1, 0]
    assert associate(np.array([10]), np.array([16]), 5).tolist() == [-1]
    assert associate(np.array([5, 1]), np.array([1, 5]), 0).tolist() == [1, 0]
    # poses: the nearest, shared (a 10 Hz log serves 30 Hz frames)
    ta, tb = np.array([0, 33, 66, 100, 133, 500]), np.array([0, 100, 200])
    assert associate(ta, tb, 50, one_to_one=False).tolist() == [0, 0, 1, 1, 1, -1]
    assert associate(ta, tb, 50).tolist() == [0, -1, -1, 1, -1, -1]
    assert associate(np.array([3]), np.array([7]), 5, one_to_one=False).tolist() == [0]


def _folder(tmp: Path, traj: np.ndarray, *, t0: float = 100.0, depth: bool = True,
            ext: str = ".jpg") -> Path:
    """Colour frames named by their time in seconds, with 16-bit depth PNGs beside them."""
    room = Room()
    folder = tmp / "frames"
    folder.mkdir()
    for ts, x, y, yaw in traj:
        t = t0 + ts
        cv2.imwrite(str(folder / f"{t:.3f}{ext}"), room.render(x, y, yaw, W, H))
        if depth:
            d = np.round(np.nan_to_num(room.depth(x, y, yaw, W, H), posinf=0) * 1000)
            cv2.imwrite(str(folder / f"{t:.3f}.png"), np.clip(d, 0, 65535).astype(np.uint16))
    return folder


def test_folder_with_a_planar_csv_and_depth_in_the_same_folder(traj: np.ndarray,
                                                               tmp_path: Path) -> None:
    folder = _folder(tmp_path, traj)
    rows = ["t,x,y,yaw"] + [f"{100 + ts:.3f},{x},{y},{yaw}" for ts, x, y, yaw in traj]
    rows[5] = f"{100 + traj[4, 0]:.3f},nan,1.0,0.0"  # a non-finite pose: frame 4
    (tmp_path / "poses.csv").write_text("\n".join(rows) + "\n")
    s = import_dataset(tmp_path / "ds", images=folder, pattern="*.jpg",
                       poses=tmp_path / "poses.csv", depth=folder, depth_pattern="*.png",
                       depth_scale_m=0.001, split_pattern=PAT, plot=False)
    assert (s.total, s.kept) == (44, 43) and s.rejected["non_finite_pose"] == 1
    assert s.depth["with_depth"] == 43
    d = Dataset.open(tmp_path / "ds")
    keep = [i for i in range(44) if i != 4]
    np.testing.assert_allclose(d.labels["x_m"], traj[keep, 1], atol=1e-6)
    assert _yaw_diff_deg(d.labels["yaw_deg"], np.degrees(traj[keep, 3])).max() < 1e-3
    assert d.geometry(0).t_map_cam is None  # planar input: no 6-DoF pose
    assert d.depth_scale_m == 0.001 and d.manifest["projection"]["up_source"] is None
    # the JPEG bytes are the source's, not a re-encode
    assert d.image_path(5).read_bytes() == (folder / d.image_path(5).name).read_bytes()
    # without the pattern the depth PNGs are taken for frames, rejected and named
    s2 = import_dataset(tmp_path / "ds2", images=folder, poses=tmp_path / "poses.csv",
                        max_dt_s=0.5, split_pattern=PAT, plot=False)
    assert s2.total == 88 and s2.rejected["image_16bit"] > 0
    assert any("--pattern" in w for w in s2.warnings)


def test_tum_trajectory_with_a_known_rotation(tmp_path: Path) -> None:
    """A camera looking along heading 30 degrees, pitched 20 degrees down, in a source world
    with z up: planar yaw 30 degrees, position unchanged."""
    room = Room()
    folder = tmp_path / "img"
    folder.mkdir()
    lines = []
    for k in range(30):
        t = 50.0 + k * 0.1
        cv2.imwrite(str(folder / f"{t:.2f}.png"), room.render(2 + 0.1 * k, 1.5, 0.3, W, H))
        yaw, pitch = math.radians(30.0) + 0.01 * k, math.radians(20.0)
        # optical axis (forward) heading yaw, tilted down by pitch; right stays horizontal
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                        -math.sin(pitch)])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        down = np.cross(fwd, right)
        r = np.stack([right, down, fwd], axis=1)
        q = quaternion_xyzw(r)
        lines.append(f"{t + 0.004:.6f} {2 + 0.1 * k} 1.5 0.7 " + " ".join(map(str, q)))
    lines[7] = f"{50.7 + 0.004:.6f} 1 2 3 0 0 0 0"  # a zero quaternion: frame 7
    del lines[20]  # frame 20 has no pose
    (tmp_path / "traj.txt").write_text("# tum\n" + "\n".join(lines) + "\n")
    s = import_dataset(tmp_path / "ds", images=folder, poses=tmp_path / "traj.txt",
                       split_pattern=PAT, plot=False)
    assert s.kept == 28 and s.rejected["non_finite_pose"] == 1 and s.rejected["no_pose"] == 1
    d = Dataset.open(tmp_path / "ds")
    ks = [k for k in range(30) if k not in (7, 20)]
    np.testing.assert_allclose(d.labels["x_m"], [2 + 0.1 * k for k in ks], atol=1e-6)
    np.testing.assert_allclose(d.labels["yaw_deg"], [30 + math.degrees(0.01 * k) for k in ks],
                               atol=1e-4)  # labels.csv keeps 4 decimals
    t_map_cam = d.geometry(0).t_map_cam
    assert t_map_cam is not None and t_map_cam[2, 3] == pytest.approx(0.7)


def test_per_frame_matrices_matched_by_stem(tmp_path: Path) -> None:
    room = Room()
    img, mats = tmp_path / "img", tmp_path / "poses"
    img.mkdir()
    mats.mkdir()
    for k in range(24):
        cv2.imwrite(str(img / f"frame{k:04d}.png"), room.render(1 + 0.2 * k, 1.0, 0.0, W, H))
        m = room.t_world_cam(1 + 0.2 * k, 1.0, math.radians(10 * k))
        np.savetxt(mats / f"frame{k:04d}.txt", m)
    (mats / "frame0003.txt").unlink()                          # no matrix
    (mats / "frame0005.txt").write_text("1 2 3\n")             # malformed
    bad = np.eye(4)
    bad[0, 0] = 2.0
    np.savetxt(mats / "frame0006.txt", bad)                    # not a rotation
    with pytest.raises(UsageError, match="--fps"):
        import_dataset(tmp_path / "ds", images=img, poses=mats, split_pattern=PAT)
    s = import_dataset(tmp_path / "ds", images=img, poses=mats, fps=5.0, split_pattern=PAT,
                       plot=False)
    assert s.source_format == "matrices" and s.kept == 21
    assert (s.rejected["no_matrix_file"], s.rejected["bad_matrix"],
            s.rejected["not_a_rotation"]) == (1, 1, 1)
    d = Dataset.open(tmp_path / "ds")
    ks = [k for k in range(24) if k not in (3, 5, 6)]
    np.testing.assert_allclose(d.labels["x_m"], [1 + 0.2 * k for k in ks], atol=1e-6)
    assert _yaw_diff_deg(d.labels["yaw_deg"], [(10 * k) for k in ks]).max() < 1e-4
    assert d.labels["t_ns"][1] - d.labels["t_ns"][0] == 200_000_000  # 5 fps, name order


def test_option_parsers(tmp_path: Path) -> None:
    k = tmp_path / "K.txt"
    k.write_text("# K\n525.0 0 319.5\n0 525.0 239.5\n0 0 1\n")
    assert parse_intrinsics(str(k)) == (525.0, 525.0, 319.5, 239.5)
    assert parse_intrinsics("517.3 516.5 318.6 255.3") == (517.3, 516.5, 318.6, 255.3)
    for bad in ("1 2 3", "0 1 2 3", "a b c d"):
        with pytest.raises(UsageError):
            parse_intrinsics(bad)
    k.write_text("525 1 319.5\n0 525 239.5\n0 0 1\n")
    with pytest.raises(UsageError, match="pinhole"):
        parse_intrinsics(str(k))
    assert parse_up("z").tolist() == [0, 0, 1] and parse_up("-y").tolist() == [0, -1, 0]
    assert parse_up("0 0 2").tolist() == [0, 0, 1]
    assert parse_gravity("0 9.81 0").tolist() == [0, -1, 0]
    for bad in ("w", "0 0 0", "1 2"):
        with pytest.raises(UsageError):
            parse_up(bad)
    assert stem_time_ns("1305031102.175304") == 1305031102175304000
    assert stem_time_ns("1700000000123456789") == 1700000000123456789
    assert stem_time_ns("frame7") is None
    (tmp_path / "m.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n1 0 0 1\n")
    with pytest.raises(DatasetError, match="0 0 0 1"):
        read_matrix(tmp_path / "m.txt")


def test_cli_import_and_one_line_errors(tum: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    rc = main(["dataset", "import", "--tum-rgbd", str(tum), "--out", str(out), "--up=-y",
               "--intrinsics", "32 32 23.5 17.5", "--split-pattern", PAT, "--no-plot"])
    text = capsys.readouterr().out
    assert rc == 0 and "44 of 44 frames imported" in text and "split time_block" in text
    assert main(["dataset", "info", str(out), "--json"]) == 0
    assert '"frames": 44' in capsys.readouterr().out

    def err(argv: list[str]) -> str:
        assert main(["dataset", "import", *argv]) == 2
        e = capsys.readouterr().err.strip()
        assert "\n" not in e and "Traceback" not in e
        return e
    assert "already exists" in err(["--tum-rgbd", str(tum), "--out", str(out)])
    assert "needs --tum-rgbd" in err(["--out", str(tmp_path / "a")])
    assert "not a TUM RGB-D" in err(["--tum-rgbd", str(tmp_path), "--out", str(tmp_path / "b")])
    assert "--intrinsics" in err(["--tum-rgbd", str(tum), "--out", str(tmp_path / "c"),
                                  "--intrinsics", "1 2"])
    assert "--depth-scale" in err([str(tum / "rgb"), "--poses", str(tum / "groundtruth.txt"),
                                   "--depth", str(tum / "depth"), "--out", str(tmp_path / "d")])
    assert "no image matches" in err([str(tum / "rgb"), "--pattern", "*.jpg", "--poses",
                                      str(tum / "groundtruth.txt"), "--out", str(tmp_path / "e")])
    assert "no frame could be imported" in err(
        [str(tum / "rgb"), "--poses", str(tum / "groundtruth.txt"), "--max-dt", "0.001",
         "--out", str(tmp_path / "f")])
    assert "fraction" in err(["--tum-rgbd", str(tum), "--out", str(tmp_path / "g"),
                              "--select-fraction", "2"])
    assert "--up" in err(["--tum-rgbd", str(tum), "--out", str(tmp_path / "h"), "--up", "q"])
    for name in "abcdefgh":
        assert not (tmp_path / name).exists()


def test_failed_import_leaves_nothing(tum: Path, tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"n": 0}
    real = dfmt.DatasetWriter.add_image

    def flaky(self: dfmt.DatasetWriter, src: str | Path, name: str, *,
              folder: str = dfmt.IMAGES_DIR) -> str:
        calls["n"] += 1
        if calls["n"] == 20:
            raise DatasetError("disk went away")
        return real(self, src, name, folder=folder)
    monkeypatch.setattr(dfmt.DatasetWriter, "add_image", flaky)
    with pytest.raises(DatasetError, match="disk went away"):
        import_dataset(tmp_path / "ds", tum_rgbd=tum, split_pattern=PAT, plot=False)
    assert list(tmp_path.iterdir()) == []
    # an --overwrite that fails keeps the old dataset whole
    monkeypatch.setattr(dfmt.DatasetWriter, "add_image", real)
    import_dataset(tmp_path / "ds", tum_rgbd=tum, split_pattern=PAT, plot=False)
    before = (tmp_path / "ds" / "labels.csv").read_bytes()
    calls["n"] = 0
    monkeypatch.setattr(dfmt.DatasetWriter, "add_image", flaky)
    with pytest.raises(DatasetError):
        import_dataset(tmp_path / "ds", tum_rgbd=tum, up=parse_up("-y"), split_pattern=PAT,
                       plot=False, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert (tmp_path / "ds" / "labels.csv").read_bytes() == before
    assert len(Dataset.open(tmp_path / "ds")) == 44


def test_empty_split_roles_are_warned(tum: Path, tmp_path: Path) -> None:
    s = import_dataset(tmp_path / "ds", tum_rgbd=tum, plot=False)  # 100 s default pattern
    assert "split time_block: no test frames" in s.warnings
    assert "warning: split time_block: no select frames" in s.format()


# -- properties -------------------------------------------------------------------------
#: source worlds by hand: (up axis in the source, R_src_room taking room vectors to the source)
_WORLDS = {
    "z": np.eye(3),
    "-y": R_SRC_ROOM_UP_MINUS_Y,                                        # +90 deg about x
    "y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),                # -90 deg about x
    "x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),                # +90 deg about y
}


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(_WORLDS)), st.floats(-5, 5), st.floats(-5, 5),
       st.floats(-3.1, 3.1), st.floats(-1.2, 1.2))
def test_projection_recovers_the_room_pose(up: str, x: float, y: float, yaw: float,
                                           pitch: float) -> None:
    """A camera at (x, y) heading yaw, pitched, in a source world turned by hand: the planar
    pose after the up-axis alignment is (x, y, yaw) whatever the pitch."""
    fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                    -math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    t_room = np.eye(4)
    t_room[:3, :3] = np.stack([right, np.cross(fwd, right), fwd], axis=1)
    t_room[:3, 3] = (x, y, 0.5)
    r = _WORLDS[up]
    t_src = np.eye(4)
    t_src[:3, :3], t_src[:3, 3] = r @ t_room[:3, :3], r @ t_room[:3, 3]
    ps = _six_dof_poses(np.array([0]), t_src[None], gravity_alignment_of(up))
    assert ps.bad[0] == "" and ps.t_map_cam is not None
    assert (ps.x[0], ps.y[0]) == pytest.approx((x, y), abs=1e-9)
    assert math.remainder(ps.yaw[0] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(ps.t_map_cam[0], t_room, atol=1e-9)


def gravity_alignment_of(up: str) -> np.ndarray:
    return gravity_alignment(parse_up(up))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(0, 200), max_size=25), st.lists(st.integers(0, 200), max_size=25),
       st.integers(0, 30))
def test_association_properties(ta: list[int], tb: list[int], max_dt: int) -> None:
    a, b = np.array(ta, np.int64), np.array(tb, np.int64)
    m = associate(a, b, max_dt)
    hit = m[m >= 0]
    assert len(set(hit.tolist())) == hit.size  # each b used once
    assert np.all(np.abs(a[m >= 0] - b[hit]) <= max_dt)
    # maximal: no unmatched a has an unused b within reach
    free_b = np.setdiff1d(np.arange(b.size), hit)
    for lone in np.flatnonzero(m < 0):
        assert not np.any(np.abs(b[free_b] - a[lone]) <= max_dt)
    n = associate(a, b, max_dt, one_to_one=False)
    for i in range(a.size):
        d = np.abs(b - a[i]) if b.size else np.array([])
        if d.size and d.min() <= max_dt:
            assert abs(b[n[i]] - a[i]) == d.min()
        else:
            assert n[i] == -1
