"""The dataset folder format: writer/reader round trip, splits, overwrite rules."""

from __future__ import annotations

import json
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


# -- each row's frame hash: what the row is ---------------------------------------------------

def _frames(root: Path, n: int) -> list[Path]:
    root.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        p = root / f"f{i}.jpg"
        p.write_bytes(f"frame {i}".encode())
        out.append(p)
    return out


def _dataset_of(root: Path, frames: list[Path]) -> Dataset:
    with DatasetWriter(root) as w:
        for i, f in enumerate(frames):
            rel = w.add_image(f, f.name)
            w.add(LabelRow(rel, 1000 + i, 0.0, 0.0, 0.0, "s", i))
        w.write_manifest({"image": {"width": 4, "height": 3}})
    return Dataset.open(root)


def test_frame_hashes_are_the_frame_files_sha256(tmp_path: Path) -> None:
    import hashlib
    frames = _frames(tmp_path / "src", 4)
    ds = _dataset_of(tmp_path / "d", frames)
    want = [hashlib.sha256(f.read_bytes()).hexdigest() for f in frames]  # independent
    assert ds.frame_hashes().tolist() == want
    header = (tmp_path / "d" / "labels.csv").read_text().splitlines()[0]
    assert header == "image,t_ns,x_m,y_m,yaw_deg,session,frame_seq,sha256"
    # the same frames in another import, another order, another time: the same hashes
    again = _dataset_of(tmp_path / "d2", list(reversed(frames)))
    assert sorted(again.frame_hashes().tolist()) == sorted(want)


def test_a_version_2_table_without_hashes_still_reads(tmp_path: Path) -> None:
    import hashlib
    frames = _frames(tmp_path / "src", 3)
    _dataset_of(tmp_path / "d", frames)
    labels = tmp_path / "d" / "labels.csv"
    rows = [ln.rsplit(",", 1)[0] for ln in labels.read_text().splitlines()]  # drop sha256
    labels.write_text("\n".join(rows) + "\n")
    ds = Dataset.open(tmp_path / "d")
    assert ds.labels["sha256"].tolist() == ["", "", ""]
    assert ds.frame_hashes().tolist() == [hashlib.sha256(f.read_bytes()).hexdigest()
                                          for f in frames]  # computed from the files


def test_a_malformed_hash_or_an_escaping_image_path_is_refused(tmp_path: Path) -> None:
    _dataset_of(tmp_path / "d", _frames(tmp_path / "src", 2))
    labels = tmp_path / "d" / "labels.csv"
    text = labels.read_text()
    labels.write_text(text.replace(text.splitlines()[1].rsplit(",", 1)[1], "zz"))
    with pytest.raises(DatasetError, match="labels.csv:2: sha256 'zz' is not a SHA-256"):
        Dataset.open(tmp_path / "d")
    labels.write_text(text.replace("images/f0.jpg", "../../etc/passwd"))
    with pytest.raises(DatasetError, match="leaves the dataset"):
        Dataset.open(tmp_path / "d")


@pytest.mark.parametrize("absolute", [False, True])
def test_a_symlinked_frame_is_stored_as_its_target(tmp_path: Path, absolute: bool) -> None:
    import os
    frames = _frames(tmp_path / "elsewhere", 2)
    links = tmp_path / "seq"
    links.mkdir()
    for f in frames:
        target = f if absolute else Path(os.path.relpath(f, links))
        (links / f.name).symlink_to(target)
    ds = _dataset_of(tmp_path / "d", sorted(links.iterdir()))
    for i in range(2):
        p = ds.image_path(i)
        assert not p.is_symlink() and p.read_bytes() == frames[i].read_bytes()
    fifo = tmp_path / "fifo.jpg"
    os.mkfifo(fifo)
    (links / "bad.jpg").symlink_to(fifo)
    with pytest.raises(DatasetError, match="not a regular file"), \
            DatasetWriter(tmp_path / "d3") as w:
        w.add_image(links / "bad.jpg", "bad.jpg")


def test_special_files_in_a_dataset_are_refused(tmp_path: Path) -> None:
    import os
    _write(tmp_path / "d")
    (tmp_path / "d" / "splits" / "random.json").unlink()
    os.mkfifo(tmp_path / "d" / "splits" / "random.json")
    with pytest.raises(DatasetError, match="FIFO"):
        Dataset.open(tmp_path / "d").split("random")
    (tmp_path / "d" / "manifest.json").unlink()
    os.mkfifo(tmp_path / "d" / "manifest.json")
    with pytest.raises(DatasetError, match="FIFO"):
        Dataset.open(tmp_path / "d")


def test_the_manifest_writer_adds_what_every_dataset_has(tmp_path: Path) -> None:
    import hashlib
    import re

    from youbotloc import __version__
    _write(tmp_path / "d")
    doc = json.loads((tmp_path / "d" / "manifest.json").read_text())
    labels = (tmp_path / "d" / "labels.csv").read_bytes()
    assert doc["labels_sha256"] == hashlib.sha256(labels).hexdigest()
    assert (doc["format"], doc["version"]) == ("youbotloc-dataset", 3)
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", doc["created_utc"])
    assert doc["software"] == {"youbotloc": __version__}
    assert doc["camera"] == {"mode": "VGA"}  # the maker's keys kept
