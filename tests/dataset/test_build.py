"""dataset build: labels, rejections by reason, windows, camera transform, time correction."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fakes.record_world import FakeWorld, record_fake
from youbotloc.cli import main
from youbotloc.dataset.build import Window, build_dataset, camera_poses_2d, parse_image_size
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.labels import ExternalLabels
from youbotloc.errors import DatasetError, UsageError
from youbotloc.timesync.model import ClockModel
from youbotloc.types import Pose2D
from youbotloc.youbot.kinematics import base_to_camera_2d, camera_in_base, mount_transform


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory):
    world = FakeWorld(offset_s=0.35, speed_m_s=0.5)
    return record_fake(tmp_path_factory.mktemp("b") / "run1", 6.0, world=world), world


def test_ground_truth_labels_in_base_frame(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    sess, world = rec
    s = build_dataset([sess], tmp_path / "d", to_camera=False)
    d = Dataset.open(tmp_path / "d")
    assert s.kept == len(d) == 181 and s.total == 181
    assert d.manifest["label_frame"] == "base" and s.label_frame == "base"
    for i in (0, 50, 180):
        p = world.pose(int(d.labels["t_ns"][i]))
        assert d.labels["x_m"][i] == pytest.approx(p.x, abs=1e-4)
        assert d.labels["y_m"][i] == pytest.approx(p.y, abs=1e-4)
        assert d.labels["yaw_deg"][i] == pytest.approx(math.degrees(p.yaw), abs=0.01)
    assert np.all((d.labels["yaw_deg"] > -180) & (d.labels["yaw_deg"] <= 180))
    assert d.image_path(0).is_file()


def test_camera_frame_uses_the_arm_kinematics(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    sess, world = rec
    build_dataset([sess], tmp_path / "d")
    d = Dataset.open(tmp_path / "d")
    m = d.manifest
    assert m["label_frame"] == "camera"
    q = m["arm_viewing_pose"]
    assert len(q) == 5
    t_bc = camera_in_base(q, mount_transform((0.0, 0.0, 0.10), (0.0, 0.0, 0.0)))
    np.testing.assert_allclose(np.asarray(m["camera_in_base"]), t_bc, atol=1e-8)
    for i in (3, 99):
        p = world.pose(int(d.labels["t_ns"][i]))
        c = base_to_camera_2d(p, t_bc)
        assert d.labels["x_m"][i] == pytest.approx(c.x, abs=1e-4)
        assert d.labels["y_m"][i] == pytest.approx(c.y, abs=1e-4)
        assert d.labels["yaw_deg"][i] == pytest.approx(math.degrees(c.yaw), abs=0.01)


def test_vectorised_camera_transform_matches_kinematics() -> None:
    rng = np.random.default_rng(1)
    q = (2.9496, 0.65, -1.85, 3.25, 2.9234)
    t_bc = camera_in_base(q, mount_transform((0.01, 0.02, 0.1), (0.0, 0.1, 0.2)))
    x, y, yaw = rng.normal(size=20), rng.normal(size=20), rng.uniform(-math.pi, math.pi, 20)
    cx, cy, cyaw = camera_poses_2d(x, y, yaw, t_bc)
    for i in range(20):
        c = base_to_camera_2d(Pose2D(x[i], y[i], yaw[i]), t_bc)
        assert (cx[i], cy[i]) == pytest.approx((c.x, c.y), abs=1e-12)
        assert math.remainder(cyaw[i] - c.yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_time_correction_sign_end_to_end(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    """Odometry is stamped on the youBot PC's clock (350 ms ahead); corrected labels must be
    closer to the ground truth than uncorrected ones, and close in absolute terms."""
    sess, _ = rec
    truth = build_dataset([sess], tmp_path / "gt", to_camera=False)
    corr = build_dataset([sess], tmp_path / "c", label_source="odometry", to_camera=False)
    raw = build_dataset([sess], tmp_path / "r", label_source="odometry", to_camera=False,
                        time_correction=False)
    assert truth.kept > 100
    assert corr.time_correction[0]["method"] == "clock_model"
    assert corr.time_correction[0]["offset_ms_start"] == pytest.approx(350.0, abs=0.1)
    assert raw.time_correction[0]["method"] == "disabled"
    g = Dataset.open(tmp_path / "gt").labels
    c = Dataset.open(tmp_path / "c").labels
    r = Dataset.open(tmp_path / "r").labels

    def err(lab: dict[str, np.ndarray]) -> float:
        common = np.intersect1d(g["t_ns"], lab["t_ns"])
        gi = np.searchsorted(g["t_ns"], common)
        li = np.searchsorted(lab["t_ns"], common)
        return float(np.mean(np.hypot(g["x_m"][gi] - lab["x_m"][li],
                                      g["y_m"][gi] - lab["y_m"][li])))
    e_corr, e_raw = err(c), err(r)
    assert e_corr < 0.005
    assert e_raw > 0.1  # 0.35 s at 0.5 m/s is 0.175 m
    assert e_corr < e_raw
    # uncorrected, odometry stamps are 350 ms "late": the first frames have no label yet
    assert raw.rejected["before_labels"] > 0 and corr.rejected["before_labels"] == 0


def test_rejections_by_reason_and_windows(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    sess, _ = rec
    cut = tmp_path / "cut"
    shutil.copytree(sess, cut)
    lines = (cut / "ground_truth.csv").read_text().splitlines()
    # header, then 100 Hz samples: drop the first 0.5 s and 1.0 s in the middle
    kept = [lines[0]] + lines[1 + 50:1 + 200] + lines[1 + 300:]
    (cut / "ground_truth.csv").write_text("\n".join(kept) + "\n")
    s = build_dataset([cut], tmp_path / "d", to_camera=False, tolerance_s=0.1,
                      windows=[Window(0.0, 5.0, True), Window(4.0, 4.5, False)])
    # frame i is at i * 33_333_333 ns (30 fps); labels now cover [0.5, 1.99] and [3.0, 6.0] s
    assert s.rejected["before_labels"] == 16  # i = 0..15 (i = 15 is 0.499999995 s)
    assert s.rejected["label_gap"] == 31  # 1.99 s < t < 3.0 s: i = 60..90
    assert s.rejected["after_labels"] == 0
    assert s.rejected["window"] == 30 + 15  # i = 151..180 (>= 5 s); i = 121..135 (4.0-4.5 s)
    assert s.kept == 181 - 16 - 31 - 45
    assert s.label_gaps == 1 and s.max_label_gap_s == pytest.approx(1.01, abs=1e-6)
    m = Dataset.open(tmp_path / "d").manifest
    assert m["counts"]["rejected"]["label_gap"] == 31
    assert "rejected      31  label_gap" in s.format()


def test_splits_manifest_plot_and_resize(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    sess, _ = rec
    s = build_dataset([sess, sess], tmp_path / "d", image_size=(32, 24),
                      split_pattern="train:1s,skip:0.1s,select:1s,skip:0.1s,test:1s,skip:0.1s")
    d = Dataset.open(tmp_path / "d")
    assert len(d) == 362 and s.sessions == ["run1", "run1_1"]
    assert d.image_size == (32, 24)
    import cv2
    img = cv2.imread(str(d.image_path(0)))
    assert img is not None and img.shape == (24, 32, 3)
    assert d.camera["width"] == 64 and d.camera["mode"] == "FAKE"
    rs = d.split("random")
    assert sum(map(len, rs)) == 362 and len(rs.test) == 36 and len(rs.select) == 36
    assert not set(rs.train) & set(rs.test) and not set(rs.select) & set(rs.test)
    tb = d.split("time_block")
    assert len(tb.test) > 0 and len(tb.select) > 0 and not set(tb.train) & set(tb.test)
    assert sum(map(len, tb)) < 362  # the guard gaps drop frames
    assert d.split_params("time_block")["unit"] == "s"
    m = d.manifest
    for key in ("image", "camera", "label_source", "label_frame", "sessions", "counts",
                "arm_viewing_pose", "camera_in_base", "time_correction", "labels_sha256"):
        assert key in m
    assert len(m["sessions"][0]["frames_csv_sha256"]) == 64
    assert (tmp_path / "d" / "trajectory.png").stat().st_size > 1000
    assert s.plot == tmp_path / "d" / "trajectory.png"


def test_refuses_to_overwrite_and_empty_results(rec: tuple[Path, FakeWorld],
                                                tmp_path: Path) -> None:
    sess, _ = rec
    build_dataset([sess], tmp_path / "d", plot=False)
    with pytest.raises(DatasetError, match="already exists"):
        build_dataset([sess], tmp_path / "d", plot=False)
    build_dataset([sess], tmp_path / "d", plot=False, overwrite=True)
    with pytest.raises(DatasetError, match="no frame could be labelled"):
        build_dataset([sess], tmp_path / "e", windows=[Window(100.0, 200.0)])
    with pytest.raises(UsageError):
        build_dataset([], tmp_path / "f")


def test_external_tum_labels_on_realtime(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    """A motion-capture log in Unix time, mapped with the session's realtime-mono stamp."""
    from youbotloc.record.session import Session
    sess, world = rec
    se = Session.open(sess)
    d = se.meta["start"]["host_realtime_ns"] - se.meta["start"]["host_mono_ns"]
    lines = []
    for t in range(int(se.frames["t_ns"][0]) - 10**8, int(se.frames["t_ns"][-1]) + 10**8,
                   10_000_000):
        p = world.pose(t)
        lines.append(f"{(t + d) / 1e9:.9f} {p.x} {p.y} 0 0 0 {math.sin(p.yaw / 2)} "
                     f"{math.cos(p.yaw / 2)}")
    (tmp_path / "mocap.tum").write_text("\n".join(lines) + "\n")
    ext = ExternalLabels(tmp_path / "mocap.tum", clock="host_realtime")
    s = build_dataset([sess], tmp_path / "d", label_source="external", external=ext,
                      to_camera=False)
    assert s.kept == 181
    lab = Dataset.open(tmp_path / "d").labels
    p = world.pose(int(lab["t_ns"][77]))
    assert lab["x_m"][77] == pytest.approx(p.x, abs=1e-3)
    with pytest.raises(DatasetError, match="needs a pose log"):
        build_dataset([sess], tmp_path / "e", label_source="external")


def test_window_and_size_parsing() -> None:
    assert Window.parse(":1200") == Window(0.0, 1200.0, True)
    assert Window.parse("10:", keep=False).end_s == math.inf
    with pytest.raises(UsageError):
        Window.parse("5")
    with pytest.raises(UsageError):
        Window.parse("5:1")
    assert parse_image_size("336x188") == (336, 188)
    with pytest.raises(UsageError):
        parse_image_size("336")


def test_external_labels_from_a_bag_topic(rec: tuple[Path, FakeWorld], tmp_path: Path) -> None:
    """E.g. motion capture recorded into a bag: here the session's own exported ground truth,
    whose stamps are on host_mono like the frames."""
    from youbotloc.record.bag_export import export_session
    sess, world = rec
    export_session(sess, tmp_path / "s.mcap")
    ext = ExternalLabels(tmp_path / "s.mcap", topic="/ground_truth")
    s = build_dataset([sess], tmp_path / "d", label_source="external", external=ext,
                      to_camera=False)
    assert s.kept == 181
    lab = Dataset.open(tmp_path / "d").labels
    p = world.pose(int(lab["t_ns"][40]))
    assert (lab["x_m"][40], lab["y_m"][40]) == pytest.approx((p.x, p.y), abs=1e-4)
    with pytest.raises(DatasetError, match="needs a topic"):
        build_dataset([sess], tmp_path / "e", label_source="external",
                      external=ExternalLabels(tmp_path / "s.mcap"))


def test_a_config_and_keyword_arguments_build_the_same(rec: tuple[Path, FakeWorld],
                                                       tmp_path: Path) -> None:
    """The ``dataset_build`` section and the older keyword arguments are one set of settings:
    the same labels, splits and manifest (bar its creation time) either way."""
    import json

    from youbotloc.config import DatasetBuildConfig, SplitConfig
    sess, _ = rec
    cfg = DatasetBuildConfig(label_source="odometry", base_frame=True, tolerance_s=0.2,
                             plot=False, split=SplitConfig(pattern="train:20,skip:2,test:8",
                                                           seed=5))
    build_dataset([sess], tmp_path / "a", cfg)
    build_dataset([sess], tmp_path / "b", label_source="odometry", to_camera=False,
                  tolerance_s=0.2, plot=False, split_pattern="train:20,skip:2,test:8", seed=5)
    for name in ("labels.csv", "splits/random.json", "splits/time_block.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    ma, mb = (json.loads((tmp_path / d / "manifest.json").read_text()) for d in "ab")
    assert ma.pop("created_utc") and mb.pop("created_utc")
    assert ma == mb and ma["label_frame"] == "base" and ma["tolerance_s"] == 0.2


def test_the_clock_refit_takes_timesync_outlier_sigma(rec: tuple[Path, FakeWorld], tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """``dataset build`` refits the session's clock model with the user's
    ``timesync.outlier_sigma``, as the live monitor and ``timesync check`` fit it."""
    seen: list[float] = []
    fit = ClockModel.fit.__func__  # type: ignore[attr-defined]

    def spy(cls: type[ClockModel], ms: Any, outlier_sigma: float = 3.0, **kw: Any) -> Any:
        seen.append(outlier_sigma)
        return fit(cls, ms, outlier_sigma, **kw)

    monkeypatch.setattr(ClockModel, "fit", classmethod(spy))
    sess, _ = rec
    assert main(["--set", "timesync.outlier_sigma=1.75", "dataset", "build", str(sess),
                 "--out", str(tmp_path / "d"), "--labels", "odometry"]) == 0
    assert seen and set(seen) == {1.75}
