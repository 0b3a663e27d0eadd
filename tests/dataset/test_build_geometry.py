"""dataset build: geometry.csv, the right eye, intrinsics, labels that do not belong to the
frames, non-finite labels, atomic output, split checks."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.fakes.record_world import VIEWING_Q, FakeWorld, record_fake
from youbotloc.cli import main
from youbotloc.dataset import build as dbuild
from youbotloc.dataset.build import build_dataset
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.labels import ExternalLabels
from youbotloc.errors import DatasetError
from youbotloc.geometry import camera_planar
from youbotloc.youbot.kinematics import camera_in_base, mount_transform


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory):
    world = FakeWorld(offset_s=0.35, speed_m_s=0.5)
    return record_fake(tmp_path_factory.mktemp("g") / "run1", 3.0, world=world), world


def _edit_meta(sess: Path, **changes: object) -> None:
    meta = json.loads((sess / "session.json").read_text())
    for k, v in changes.items():
        node = meta
        *path, last = k.split("__")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = v
    (sess / "session.json").write_text(json.dumps(meta))


def _t_base_cam() -> np.ndarray:
    return camera_in_base(VIEWING_Q, mount_transform((0.0, 0.0, 0.10), (0.0, 0.0, 0.0)))


def test_geometry_csv_has_t_map_cam_of_every_frame(rec: tuple[Path, FakeWorld],
                                                   tmp_path: Path) -> None:
    sess, world = rec
    build_dataset([sess], tmp_path / "d", plot=False)
    d = Dataset.open(tmp_path / "d")
    t_bc = _t_base_cam()
    for i in (0, 40, len(d) - 1):
        p = world.pose(int(d.labels["t_ns"][i]))
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        t_mb = np.array([[c, -s, 0, p.x], [s, c, 0, p.y], [0, 0, 1, 0], [0, 0, 0, 1]])
        t_mc = d.geometry(i).t_map_cam
        assert t_mc is not None
        np.testing.assert_allclose(t_mc, t_mb @ t_bc, atol=2e-6)
        # the planar camera label is the projection of the same camera pose
        cp = camera_planar(t_mc)
        assert (d.labels["x_m"][i], d.labels["y_m"][i]) == pytest.approx((cp.x, cp.y), abs=1e-5)
        assert d.labels["yaw_deg"][i] == pytest.approx(math.degrees(cp.yaw), abs=1e-3)
    # base-frame labels carry the same camera pose
    build_dataset([sess], tmp_path / "b", to_camera=False, plot=False)
    b = Dataset.open(tmp_path / "b")
    got, want = b.geometry(40).t_map_cam, d.geometry(40).t_map_cam
    assert got is not None and want is not None
    np.testing.assert_allclose(got, want, atol=1e-8)


def test_right_eye_stereo_and_scaled_intrinsics(rec: tuple[Path, FakeWorld],
                                                tmp_path: Path) -> None:
    """A session written as the recorder does with a stereo camera (contracts: right/<same
    name>, camera.stereo and camera.intrinsics in session.json)."""
    sess, _ = rec
    s2 = tmp_path / "stereo"
    shutil.copytree(sess, s2)
    (s2 / "right").mkdir()
    frames = sorted((s2 / "frames").iterdir())
    for f in frames:
        img = cv2.imread(str(f))
        assert img is not None
        cv2.imwrite(str(s2 / "right" / f.name), 255 - img)
    _edit_meta(s2, camera__stereo={"baseline_m": 0.12},
               camera__intrinsics={"fx": 40.0, "fy": 40.0, "cx": 31.5, "cy": 23.5,
                                   "width": 64, "height": 48})
    build_dataset([s2], tmp_path / "d", plot=False)
    d = Dataset.open(tmp_path / "d")
    assert d.stereo_baseline_m == 0.12
    assert d.intrinsics == (40.0, 40.0, 31.5, 23.5)
    g = d.geometry(5)
    name = Path(str(d.labels["image"][5])).name
    assert g.right.startswith("right/")
    assert (d.root / g.right).read_bytes() == (s2 / "right" / name).read_bytes()
    # resized: both eyes at the stored size, intrinsics scaled (pixel centres: (c+.5)s-.5)
    build_dataset([s2], tmp_path / "r", image_size=(32, 24), plot=False)
    r = Dataset.open(tmp_path / "r")
    assert r.intrinsics == pytest.approx((20.0, 20.0, 15.5, 11.5))
    right = cv2.imread(str(r.root / r.geometry(0).right))
    assert right is not None and right.shape == (24, 32, 3)
    # right frames without a recorded baseline: carried, warned, no manifest stereo
    _edit_meta(s2, camera__stereo=None)
    s = build_dataset([s2], tmp_path / "n", plot=False)
    assert any("baseline" in w for w in s.warnings)
    assert Dataset.open(tmp_path / "n").stereo_baseline_m is None


def _replayed(sess: Path, tmp: Path, *, camera: str = "replay", base: str = "SimBase") -> Path:
    out = tmp / f"{camera}_{base}"
    shutil.copytree(sess, out)
    _edit_meta(out, devices__camera={"plugin": camera}, devices__base={"plugin": base},
               devices__arm={"plugin": "SimArm"})
    return out


def test_simulator_ground_truth_never_labels_replayed_frames(
        rec: tuple[Path, FakeWorld], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sess, world = rec
    rp = _replayed(sess, tmp_path)
    with pytest.raises(DatasetError, match="not the simulator"):
        build_dataset([rp], tmp_path / "d", label_source="ground_truth")
    rc = main(["dataset", "build", str(rp), "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--labels-file" in err and "\n" not in err
    rc = main(["dataset", "build", str(rp), "--out", str(tmp_path / "d"),
               "--labels", "ground_truth"])
    assert rc == 2 and "not the simulator" in capsys.readouterr().err
    # a real camera on a real base: auto falls back to the odometry
    real = _replayed(sess, tmp_path, camera="v4l2", base="EthercatBase")
    assert main(["dataset", "build", str(real), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    assert "label source: odometry" in capsys.readouterr().out
    # external poses of a replay, moved by the simulated arm: built, with a warning
    lines = ["t_ns,x,y,yaw"]
    for t in range(world.t0, world.t0 + 4 * 10**9, 10**7):
        p = world.pose(t)
        lines.append(f"{t},{p.x},{p.y},{p.yaw}")
    (tmp_path / "poses.csv").write_text("\n".join(lines) + "\n")
    s = build_dataset([rp], tmp_path / "e", label_source="external",
                      external=ExternalLabels(tmp_path / "poses.csv"), plot=False)
    assert any("simulated arm" in w and "--labels-frame camera" in w for w in s.warnings)
    s = build_dataset([rp], tmp_path / "f", label_source="external", plot=False,
                      external=ExternalLabels(tmp_path / "poses.csv", frame="camera"))
    assert s.warnings == [] or not any("simulated arm" in w for w in s.warnings)
    assert Dataset.open(tmp_path / "f").manifest["camera"]["frame_source"] == "replay"


def test_non_finite_and_absurd_labels_are_rejected_by_reason(rec: tuple[Path, FakeWorld],
                                                             tmp_path: Path) -> None:
    sess, world = rec
    lines = ["t_ns,x,y,yaw"]
    for k, t in enumerate(range(world.t0, world.t0 + 4 * 10**9, 10**7)):
        p = world.pose(t)
        x = "nan" if 100 <= k < 110 else (5e6 if 200 <= k < 205 else p.x)
        lines.append(f"{t},{x},{p.y},{p.yaw}")
    (tmp_path / "poses.csv").write_text("\n".join(lines) + "\n")
    s = build_dataset([sess], tmp_path / "d", label_source="external", to_camera=False,
                      external=ExternalLabels(tmp_path / "poses.csv"), plot=False)
    # labels every 10 ms: a frame is bad when a neighbouring label sample is
    from youbotloc.record.session import Session
    rel = (Session.open(sess).frames["t_ns"] - world.t0) / 1e9
    assert s.rejected["non_finite_label"] == int(np.sum((rel > 0.99) & (rel < 1.10)))
    assert s.rejected["absurd_label"] == int(np.sum((rel > 1.99) & (rel < 2.05)))
    assert s.rejected["non_finite_label"] >= 3 and s.rejected["absurd_label"] >= 1
    lab = Dataset.open(tmp_path / "d").labels
    assert np.all(np.isfinite(lab["x_m"])) and np.abs(lab["x_m"]).max() < 10
    assert s.kept == 91 - s.rejected["non_finite_label"] - s.rejected["absurd_label"]


def test_failed_build_leaves_nothing_half_written(rec: tuple[Path, FakeWorld], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    sess, _ = rec
    calls = {"n": 0}
    real = dbuild._resize_to

    def flaky(src: Path, dst: Path, size: tuple[int, int]) -> None:
        calls["n"] += 1
        if calls["n"] == 30:
            raise DatasetError(f"{src}: cannot decode image")
        real(src, dst, size)
    monkeypatch.setattr(dbuild, "_resize_to", flaky)
    with pytest.raises(DatasetError, match="cannot decode"):
        build_dataset([sess], tmp_path / "d", image_size=(32, 24), workers=1)
    assert list(tmp_path.iterdir()) == []
    build_dataset([sess], tmp_path / "d", plot=False)
    before = (tmp_path / "d" / "labels.csv").read_bytes()
    calls["n"] = 0
    with pytest.raises(DatasetError):
        build_dataset([sess], tmp_path / "d", image_size=(32, 24), workers=1, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    assert (tmp_path / "d" / "labels.csv").read_bytes() == before
    assert len(Dataset.open(tmp_path / "d")) == 91


def test_split_options_checked_and_empty_roles_warned(rec: tuple[Path, FakeWorld], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    sess, _ = rec
    for bad in (["--select-fraction", "2"], ["--test-fraction", "-0.1"],
                ["--select-fraction", "0.6", "--test-fraction", "0.5"],
                ["--split-pattern", "train:10,test:5s"], ["--split-offset", "-1"]):
        rc = main(["dataset", "build", str(sess), "--out", str(tmp_path / "x"), *bad])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "\n" not in err, bad
    assert not (tmp_path / "x").exists()
    rc = main(["dataset", "build", str(sess), "--out", str(tmp_path / "d"), "--no-plot",
               "--test-fraction", "0"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "warning: split time_block: no select frames" in out  # 3 s < the 60 s train block
    assert "warning: split random: no test frames" in out
