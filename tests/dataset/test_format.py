"""The dataset folder format: writer/reader round trip, splits, overwrite rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from youbotloc.dataset.format import (
    Dataset,
    DatasetWriter,
    FrameGeometry,
    LabelRow,
    Split,
    parse_block_pattern,
    random_split,
    time_block_split,
)
from youbotloc.errors import DatasetError
from youbotloc.geometry import wrap_deg


def _write(root: Path, n: int = 5, overwrite: bool = False, img: bytes = b"x") -> None:
    with DatasetWriter(root, overwrite=overwrite) as w:
        for i in range(n):
            src = root.parent / f"src{i}.jpg"
            src.write_bytes(img)
            rel = w.add_image(src, f"s/{i:06d}.jpg")
            w.add(LabelRow(rel, 1000 + i, 0.5 * i, -0.25 * i, 190.0 * i, "s", i))
        if n == 5:
            w.write_split("random", Split(np.array([0, 1]), np.array([2]), np.array([3, 4])))
            w.write_split("time_block", Split(np.array([0, 1]), np.array([], int),
                                              np.array([4])))
        w.write_manifest({"image": {"width": 4, "height": 3}, "camera": {"mode": "VGA"}})


def test_round_trip(tmp_path: Path) -> None:
    _write(tmp_path / "d")
    d = Dataset.open(tmp_path / "d")
    assert len(d) == 5
    assert d.labels["t_ns"].tolist() == [1000, 1001, 1002, 1003, 1004]
    assert d.labels["yaw_deg"].tolist() == [wrap_deg(190.0 * i) for i in range(5)]
    assert d.image_size == (4, 3) and d.camera == {"mode": "VGA"}
    assert d.image_path(2).read_bytes() == b"x"
    sp = d.split("random")
    assert sp.train.tolist() == [0, 1] and sp.select.tolist() == [2]
    assert sp.test.tolist() == [3, 4] and sp.fit_rows.tolist() == [0, 1, 2]
    assert len(d.manifest_hash) == 64
    assert d.geometry(0).t_map_cam is None and d.intrinsics is None


def test_version_1_split_reads_as_test(tmp_path: Path) -> None:
    _write(tmp_path / "d")
    (tmp_path / "d" / "splits" / "random.json").write_text('{"train": [0, 1, 2], "val": [3]}')
    sp = Dataset.open(tmp_path / "d").split("random")
    assert sp.train.tolist() == [0, 1, 2] and sp.select.size == 0 and sp.test.tolist() == [3]


def test_overlapping_roles_are_refused(tmp_path: Path) -> None:
    _write(tmp_path / "d")
    (tmp_path / "d" / "splits" / "random.json").write_text(
        '{"train": [0, 1], "select": [1], "test": [3]}')
    with pytest.raises(DatasetError, match="overlap"):
        Dataset.open(tmp_path / "d").split("random")


def test_geometry_round_trip(tmp_path: Path) -> None:
    root = tmp_path / "g"
    t = np.eye(4)
    t[:3, 3] = (1.0, -2.0, 0.5)
    with DatasetWriter(root) as w:
        for i in range(3):
            src = tmp_path / f"c{i}.png"
            src.write_bytes(b"c")
            rel = w.add_image(src, f"{i}.png")
            dep = w.add_image(src, f"{i}.png", folder="depth") if i != 1 else ""
            w.add(LabelRow(rel, i, 0.0, 0.0, 0.0, "s", i),
                  FrameGeometry(depth=dep, t_map_cam=t if i == 2 else None))
        w.write_manifest({"intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240},
                          "depth": {"dir": "depth", "scale_m": 0.001}})
    d = Dataset.open(root)
    assert d.geometry(0).depth == "depth/0.png" and d.geometry(1).depth == ""
    assert d.geometry(0).t_map_cam is None
    np.testing.assert_array_equal(d.geometry(2).t_map_cam, t)
    assert d.intrinsics == (500.0, 500.0, 320.0, 240.0) and d.depth_scale_m == 0.001


def test_non_finite_label_is_refused(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path / "n") as w, pytest.raises(DatasetError, match="non-finite"):
        w.add(LabelRow("images/a.png", 0, float("nan"), 0.0, 0.0, "s", 0))


def test_overwrite_replaces_everything(tmp_path: Path) -> None:
    _write(tmp_path / "d", n=5)
    with pytest.raises(DatasetError, match="already exists"):
        _write(tmp_path / "d", n=2)
    _write(tmp_path / "d", n=2, overwrite=True)
    assert len(Dataset.open(tmp_path / "d")) == 2
    assert sorted(p.name for p in (tmp_path / "d" / "images" / "s").iterdir()) == [
        "000000.jpg", "000001.jpg"]  # no stale images from the first build


def test_overwrite_refuses_a_foreign_folder(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "thesis.docx").write_text("precious")
    with pytest.raises(DatasetError, match="not a youbotloc dataset"):
        _write(tmp_path / "d", overwrite=True)
    assert (tmp_path / "d" / "thesis.docx").read_text() == "precious"


def test_bad_split_and_missing(tmp_path: Path) -> None:
    _write(tmp_path / "d")
    d = Dataset.open(tmp_path / "d")
    with pytest.raises(DatasetError, match="unknown split"):
        d.split("kfold")
    (tmp_path / "d" / "splits" / "random.json").write_text('{"train": [9], "val": []}')
    with pytest.raises(DatasetError, match="out of range"):
        d.split("random")
    with pytest.raises(DatasetError, match="not a youbotloc dataset"):
        Dataset.open(tmp_path)


def test_time_block_split_gap_and_random_split() -> None:
    t = np.arange(0, 100 * 10**9, 10**8)  # 100 s at 10 Hz
    sp = time_block_split(t, "train:20s,skip:1s,select:8s,skip:1s,test:19s,skip:1s")
    rel = t / 1e9
    # hand-worked: each 50 s period is train [0, 20), select [21, 29), test [30, 49)
    assert np.all(((rel[sp.test] % 50) >= 30 - 1e-9) & ((rel[sp.test] % 50) < 49))
    assert np.all(((rel[sp.select] % 50) >= 21 - 1e-9) & ((rel[sp.select] % 50) < 29))
    assert len(sp.test) == 2 * 190 and len(sp.select) == 2 * 80 and len(sp.train) == 2 * 200
    # no training frame within 1 s of a test frame
    assert np.min(np.abs(rel[sp.train][:, None] - rel[sp.test][None, :])) >= 1.0 - 1e-9
    rs = random_split(100, select_fraction=0.1, test_fraction=0.2, seed=3)
    assert len(rs.test) == 20 and len(rs.select) == 10
    assert len(set(rs.train) | set(rs.select) | set(rs.test)) == 100


def test_frame_pattern_reproduces_a_published_protocol() -> None:
    """"train on 160 of every 200 frames, skip 10, test on 30" over 1000 frames."""
    t = np.sort(np.random.default_rng(0).integers(0, 10**12, 1000))
    sp = time_block_split(t, parse_block_pattern("train:160,skip:10,test:30"))
    assert len(sp.train) == 800 and len(sp.test) == 150 and len(sp.select) == 0
    assert list(sp.test[:3]) == [170, 171, 172] and list(sp.train[160:163]) == [200, 201, 202]


@pytest.mark.parametrize("bad", ["train:10", "test:5", "train:1s,test:5", "bogus:1,test:1",
                                 "train:-1,test:1", "train:1.5,test:1", "train:nan,test:1"])
def test_bad_patterns_are_refused(bad: str) -> None:
    with pytest.raises(DatasetError):
        parse_block_pattern(bad)
