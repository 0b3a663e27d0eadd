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
    assert meta["rows"] == [0, 1, 2, 5] and meta["content_sha256"] == content_hash(arrays, meta)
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


# -- the header is hashed and checked; sizes are bounded before anything is inflated ----------

def _resave_header(path: Path, change: dict, *, rehash: bool = True) -> None:
    """Rewrite the header with ``change`` applied (and, with ``rehash``, a content hash that
    fits it, as a careful forger would), leaving the arrays' bytes as they are."""
    arrays, meta, _ = load_map(path)
    meta.update(change)
    if rehash:
        meta["content_sha256"] = content_hash(arrays, meta)
    header = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    _rewrite(path, {"meta.npy": _npy(header)})


def test_the_header_is_under_the_content_hash(map_path: Path) -> None:
    _resave_header(map_path, {"rows": []}, rehash=False)  # emptied row list: caught by the hash
    with pytest.raises(MapError, match="does not match its hash"):
        load_map(map_path)


def test_an_emptied_row_list_is_refused_even_with_a_new_hash(map_path: Path) -> None:
    _resave_header(map_path, {"rows": []})
    with pytest.raises(MapError, match="keyframe rows are not among its rows"):
        load_map(map_path)


@pytest.mark.parametrize("change, match", [
    ({"intrinsics": {"fx": 0.0, "fy": 500.0, "cx": 320.0, "cy": 240.0}}, "focal lengths"),
    ({"intrinsics": {"fx": -500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0}}, "focal lengths"),
    ({"intrinsics": {"fx": "500", "fy": 500.0, "cx": 320.0, "cy": 240.0}}, "intrinsics"),
    ({"intrinsics": None}, "intrinsics"),
    ({"image_size": [0, 480]}, "image_size"),
    ({"image_size": [640]}, "image_size"),
    ({"image_size": "640x480"}, "image_size"),
    ({"image_size": [60000, 60000]}, "image_size"),
    ({"label_frame": "world"}, "label_frame"),
    ({"label_frame": "base", "t_base_cam": None}, "t_base_cam"),
    ({"t_base_cam": [[1, 2], [3, 4]]}, "t_base_cam"),
    ({"rows": "all"}, "rows"),
    ({"rows": [0, 1, -5]}, "rows"),
    ({"rows": [0, 0, 1]}, "twice"),
    ({"frame_sha256": ["abc"]}, "frame_sha256"),
    ({"config": [1, 2]}, "config must be a mapping"),
    ({"features": 7}, "features"),
    ({"features": "sift"}, "descriptors"),
])
def test_malformed_header_fields_are_one_line_map_errors(map_path: Path, change: dict,
                                                         match: str) -> None:
    _resave_header(map_path, change)
    with pytest.raises(MapError, match=match) as info:
        MapLocalizer.open(map_path)
    assert "\n" not in str(info.value)
    ok, line = check_map(map_path)
    assert not ok and "\n" not in line


def test_a_nan_focal_length_is_refused(map_path: Path) -> None:
    arrays, meta, _ = load_map(map_path)
    meta["intrinsics"]["fx"] = float("nan")
    header = np.frombuffer(json.dumps(meta).encode(), np.uint8)  # json writes NaN
    _rewrite(map_path, {"meta.npy": _npy(header)})
    with pytest.raises(MapError, match="non-finite"):
        load_map(map_path)


def test_a_header_nested_100000_deep_is_refused(map_path: Path) -> None:
    deep = b"[" * 100_000 + b"]" * 100_000
    _rewrite(map_path, {"meta.npy": _npy(np.frombuffer(deep, np.uint8))})
    with pytest.raises(MapError, match="nested too deep"):
        load_map(map_path)


def test_raw_bytes_as_the_header_member_are_refused(map_path: Path) -> None:
    _rewrite(map_path, {"meta.npy": b'{"format": "youbotloc-map"}'})
    with pytest.raises(MapError, match="not a numpy array"):
        load_map(map_path)


def test_a_header_of_another_dtype_is_refused(map_path: Path) -> None:
    _rewrite(map_path, {"meta.npy": _npy(np.zeros((3, 3)))})
    with pytest.raises(MapError, match="not UTF-8 bytes"):
        load_map(map_path)


def test_a_plain_npy_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "m.npz"
    np.save(p.with_suffix(".npy"), np.zeros(10))
    p.with_suffix(".npy").rename(p)
    with pytest.raises(MapError, match="plain .npy"):
        load_map(p)


def test_a_wrong_retrieval_width_is_refused(map_path: Path) -> None:
    arrays, meta, _ = load_map(map_path)
    arrays["kf_global"] = arrays["kf_global"][:, :100].copy()
    from youbotloc.localize.mapfile import save_map
    save_map(map_path, arrays, {k: v for k, v in meta.items()
                                if k not in ("arrays", "content_sha256")})
    with pytest.raises(MapError, match="'kf_global' is 100 wide"):
        load_map(map_path)


def _member_declaring(shape: tuple[int, ...]) -> bytes:
    """A .npy member whose header declares ``shape`` float32 but holds only a few bytes."""
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f4", "fortran_order": False,
                                               "shape": shape})
    return hdr.getvalue() + b"\0" * 64


def test_a_member_declaring_ten_to_the_eleven_rows_is_refused_before_allocating(
        map_path: Path) -> None:
    _rewrite(map_path, {"xyz.npy": _member_declaring((10**11, 3))})
    with pytest.raises(MapError, match="'xyz'"):
        load_map(map_path)


def test_a_header_declaring_huge_arrays_is_refused_before_reading(map_path: Path) -> None:
    arrays, meta, _ = load_map(map_path)
    meta["arrays"]["xyz"]["shape"] = [10**11, 3]
    meta["content_sha256"] = "0" * 64
    _rewrite(map_path, {"meta.npy": _npy(np.frombuffer(json.dumps(meta).encode(), np.uint8))})
    with pytest.raises(MapError, match=r"declares \(100000000000, 3\)"):
        load_map(map_path)


def test_a_compressed_member_is_refused_before_inflating(map_path: Path) -> None:
    """A zip bomb: a small deflated member that would inflate to 64 MiB (2 GiB in the probe
    round) is refused from the zip directory alone."""
    with zipfile.ZipFile(map_path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["xyz.npy"] = _member_declaring((1 << 24, 1))[:-64] + b"\0" * (1 << 26)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for n, b in members.items():
            z.writestr(n, b)
    map_path.write_bytes(buf.getvalue())
    assert map_path.stat().st_size < 1 << 20
    with pytest.raises(MapError, match="compressed"):
        load_map(map_path)


def test_a_version_1_map_is_refused_with_the_way_out(map_path: Path) -> None:
    _resave_header(map_path, {"version": 1}, rehash=False)
    with pytest.raises(MapError, match="rebuild it with 'youbotloc map build'"):
        load_map(map_path)


@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_special_files_as_the_map_are_refused_at_once(kind: str, tmp_path: Path) -> None:
    import os
    p = tmp_path / "m.npz"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "folder":
        p.mkdir()
    else:
        p = Path("/dev/zero")
    with pytest.raises(MapError, match="not a regular file"):
        MapLocalizer.open(p)
    ok, line = check_map(p)
    assert not ok and "regular file" in line
