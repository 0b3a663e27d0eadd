"""The dataset folder format: writer/reader round trip, splits, overwrite rules."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.dataset.format import (
    Dataset,
    DatasetWriter,
    LabelRow,
    random_split,
    time_block_split,
    wrap_deg,
)
from youbotloc.errors import DatasetError


def _write(root, n=5, overwrite=False, img=b"x"):
    with DatasetWriter(root, overwrite=overwrite) as w:
        for i in range(n):
            src = root.parent / f"src{i}.jpg"
            src.write_bytes(img)
            rel = w.add_image(src, f"s/{i:06d}.jpg")
            w.add(LabelRow(rel, 1000 + i, 0.5 * i, -0.25 * i, 190.0 * i, "s", i))
        w.write_split("random", [0, 1, 2], [3, 4])
        w.write_split("time_block", [0, 1], [4])
        w.write_manifest({"image": {"width": 4, "height": 3}, "camera": {"mode": "VGA"}})


def test_round_trip(tmp_path) -> None:
    _write(tmp_path / "d")
    d = Dataset.open(tmp_path / "d")
    assert len(d) == 5
    assert d.labels["t_ns"].tolist() == [1000, 1001, 1002, 1003, 1004]
    assert d.labels["yaw_deg"].tolist() == [wrap_deg(190.0 * i) for i in range(5)]
    assert d.image_size == (4, 3) and d.camera == {"mode": "VGA"}
    assert d.image_path(2).read_bytes() == b"x"
    tr, va = d.split("random")
    assert tr.tolist() == [0, 1, 2] and va.tolist() == [3, 4]
    assert len(d.manifest_hash) == 64


def test_overwrite_replaces_everything(tmp_path) -> None:
    _write(tmp_path / "d", n=5)
    with pytest.raises(DatasetError, match="already exists"):
        _write(tmp_path / "d", n=2)
    _write(tmp_path / "d", n=2, overwrite=True)
    assert len(Dataset.open(tmp_path / "d")) == 2
    assert sorted(p.name for p in (tmp_path / "d" / "images" / "s").iterdir()) == [
        "000000.jpg", "000001.jpg"]  # no stale images from the first build


def test_overwrite_refuses_a_foreign_folder(tmp_path) -> None:
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "thesis.docx").write_text("precious")
    with pytest.raises(DatasetError, match="not a youbotloc dataset"):
        _write(tmp_path / "d", overwrite=True)
    assert (tmp_path / "d" / "thesis.docx").read_text() == "precious"


def test_bad_split_and_missing(tmp_path) -> None:
    _write(tmp_path / "d")
    d = Dataset.open(tmp_path / "d")
    with pytest.raises(DatasetError, match="unknown split"):
        d.split("kfold")
    (tmp_path / "d" / "splits" / "random.json").write_text('{"train": [9], "val": []}')
    with pytest.raises(DatasetError, match="out of range"):
        d.split("random")
    with pytest.raises(DatasetError, match="not a youbotloc dataset"):
        Dataset.open(tmp_path)


@given(st.floats(-1e6, 1e6))
def test_wrap_deg_range(a: float) -> None:
    w = wrap_deg(a)
    assert -180.0 < w <= 180.0
    assert (w - a) % 360.0 == pytest.approx(0.0, abs=1e-6) or \
        (w - a) % 360.0 == pytest.approx(360.0, abs=1e-6)


def test_time_block_split_gap_and_random_split() -> None:
    t = np.arange(0, 100 * 10**9, 10**8)  # 100 s at 10 Hz
    tr, va = time_block_split(t, block_s=10.0, val_every=5, gap_s=1.0)
    rel = t / 1e9
    assert np.all((rel[va] >= 20) & (rel[va] < 30) | (rel[va] >= 70) & (rel[va] < 80))
    # no training frame within 1 s of a validation frame
    assert np.min(np.abs(rel[tr][:, None] - rel[va][None, :])) >= 1.0 - 1e-9
    tr, va = random_split(100, val_fraction=0.1, seed=3)
    assert len(va) == 10 and len(set(tr) | set(va)) == 100
