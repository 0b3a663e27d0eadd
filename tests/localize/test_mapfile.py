"""The map file: round trip, and every way a changed file is refused."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.localize import synth
from youbotloc.localize.doctor import check_map
from youbotloc.localize.errors import MapError
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.localize.mapfile import VERSION, content_hash, load_map


@pytest.fixture()
def map_path(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    pts = synth.random_points(rng, 300, (0.0, 0.0))
    path = tmp_path / "m.npz"
    synth.write_map(path, [(synth.camera(0.0, 0.0, 0.0), pts, synth.descriptors(rng, 300), 0)],
                    rows=[0, 1, 2, 5])
    return path


def _rewrite(path: Path, change: dict) -> None:
    """Rewrite the archive with some members replaced (bytes as given)."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members.update(change)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    path.write_bytes(buf.getvalue())


def _npy(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.save(b, a, allow_pickle=True)
    return b.getvalue()


def test_round_trip(map_path: Path) -> None:
    arrays, meta, sha = load_map(map_path)
    assert sha == hashlib.sha256(map_path.read_bytes()).hexdigest()
    assert meta["format"] == "youbotloc-map" and meta["version"] == VERSION
    assert meta["rows"] == [0, 1, 2, 5] and meta["content_sha256"] == content_hash(arrays)
    assert arrays["kf_t_map_cam"].shape == (1, 4, 4) and arrays["desc"].dtype == np.uint8
    loc = MapLocalizer.open(map_path, expect_sha256=sha.upper())
    assert loc.sha256 == sha and list(loc.rows) == [0, 1, 2, 5] and loc.keyframes == 1
    ok, line = check_map(map_path)
    assert ok and "1 keyframes" in line


def test_wrong_pin_is_refused(map_path: Path) -> None:
    with pytest.raises(MapError, match="pinned"):
        MapLocalizer.open(map_path, expect_sha256="0" * 64)
    ok, line = check_map(map_path, expect_sha256="0" * 64)
    assert not ok and "\n" not in line


def test_changed_bytes_and_truncation_are_refused(map_path: Path) -> None:
    data = bytearray(map_path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    map_path.write_bytes(bytes(data))
    with pytest.raises(MapError):
        MapLocalizer.open(map_path)
    map_path.write_bytes(bytes(data[: len(data) // 3]))
    with pytest.raises(MapError, match="corrupt or truncated|not a valid map"):
        MapLocalizer.open(map_path)
    map_path.write_bytes(b"")
    with pytest.raises(MapError):
        MapLocalizer.open(map_path)


def test_changed_array_with_a_valid_zip_fails_the_content_hash(map_path: Path) -> None:
    arrays, _, _ = load_map(map_path)
    xyz = arrays["xyz"].copy()
    xyz[0, 0] += 0.5
    _rewrite(map_path, {"xyz.npy": _npy(xyz)})
    with pytest.raises(MapError, match="does not match its hash"):
        MapLocalizer.open(map_path)


def test_pickle_inside_is_refused(map_path: Path) -> None:
    evil = np.array([{"a": 1}], dtype=object)
    _rewrite(map_path, {"kf_rows.npy": _npy(evil)})
    with pytest.raises(MapError, match="pickle"):
        MapLocalizer.open(map_path)


def test_newer_version_is_refused(map_path: Path) -> None:
    arrays, meta, _ = load_map(map_path)
    meta["version"] = VERSION + 1
    header = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    _rewrite(map_path, {"meta.npy": _npy(header)})
    with pytest.raises(MapError, match="newer"):
        MapLocalizer.open(map_path)


def test_not_a_map_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "x.npz"
    np.savez(p, a=np.zeros(3))
    with pytest.raises(MapError, match="no header"):
        MapLocalizer.open(p)
    with pytest.raises(MapError, match="cannot read"):
        MapLocalizer.open(tmp_path / "missing.npz")
