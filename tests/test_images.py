"""youbotloc.images: the size from the header, the truncation check, the bound, the decode."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fakes.bad_inputs import png_bomb
from youbotloc.errors import DatasetError, ImageError
from youbotloc.images import (
    decode_image,
    encode_image,
    parse_header,
    probe_image,
    read_image,
    scale_image,
)
from youbotloc.types import MAX_IMAGE_SIDE

FORMATS = {"png": ".png", "jpeg": ".jpg", "bmp": ".bmp", "webp": ".webp", "tiff": ".tif"}


def _encode(fmt: str, img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(FORMATS[fmt], img)
    assert ok
    return buf.tobytes()


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(FORMATS)), st.integers(1, 300), st.integers(1, 200),
       st.sampled_from([1, 3]))
def test_the_header_gives_the_size_the_encoder_wrote(fmt: str, w: int, h: int,
                                                     channels: int) -> None:
    img = np.full((h, w, channels) if channels == 3 else (h, w), 77, np.uint8)
    data = _encode(fmt, img)
    hdr = parse_header(data, data[-65536:], len(data))
    assert (hdr.format, hdr.size, hdr.bit_depth) == (fmt, (w, h), 8)


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(["png", "jpeg", "bmp", "webp"]), st.floats(0.0, 0.999))
def test_any_cut_off_file_is_refused(fmt: str, keep: float) -> None:
    rng = np.random.default_rng(0)
    data = _encode(fmt, rng.integers(0, 255, (40, 50, 3), dtype=np.uint8))
    cut = data[: int(len(data) * keep)]
    with pytest.raises(ImageError) as info:
        parse_header(cut, cut[-65536:], len(cut))
    assert info.value.reason in ("truncated_image", "unreadable_image")
    if len(cut) > 64:  # past the signature: named as what it is
        assert info.value.reason == "truncated_image", info.value


def test_a_16_bit_depth_png_says_so(tmp_path: Path) -> None:
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), np.full((48, 64), 4000, np.uint16))
    hdr = probe_image(p)
    assert (hdr.bit_depth, hdr.channels, hdr.size) == (16, 1, (64, 48))
    assert read_image(p, "unchanged").dtype == np.uint16


def test_a_74_byte_png_declaring_60000_squared_is_refused_unread(tmp_path: Path) -> None:
    p = tmp_path / "bomb.png"
    p.write_bytes(png_bomb())
    assert p.stat().st_size < 100
    for call in (probe_image, read_image):
        with pytest.raises(ImageError, match="60000x60000") as info:
            call(p)
        assert info.value.reason == "image_too_large"
    assert isinstance(info.value, DatasetError)


def test_the_largest_side_taken_is_the_package_bound(tmp_path: Path) -> None:
    p = tmp_path / "wide.png"
    p.write_bytes(png_bomb(MAX_IMAGE_SIDE, 2))
    assert probe_image(p).size == (MAX_IMAGE_SIDE, 2)
    p.write_bytes(png_bomb(MAX_IMAGE_SIDE + 1, 2))
    with pytest.raises(ImageError, match="largest side"):
        probe_image(p)


def test_a_truncated_jpeg_is_refused_by_read_image_which_opencv_would_decode(
        tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    data = _encode("jpeg", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    p = tmp_path / "t.jpg"
    p.write_bytes(data[: len(data) * 3 // 4])
    assert cv2.imread(str(p)) is not None  # OpenCV: a warning and a smeared image
    with pytest.raises(ImageError, match="truncated JPEG") as info:
        read_image(p)
    assert info.value.reason == "truncated_image"
    p.write_bytes(data + b"\0" * 100)  # zero padding after the end marker is fine
    assert read_image(p).shape == (48, 64, 3)


@pytest.mark.parametrize("kind", ["fifo", "device", "folder", "missing", "text"])
def test_what_is_not_an_image_file_is_refused_at_once(kind: str, tmp_path: Path) -> None:
    p = tmp_path / "x.png"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "device":
        p = Path("/dev/zero")
    elif kind == "folder":
        p.mkdir()
    elif kind == "text":
        p.write_text("not an image\n")
    with pytest.raises(ImageError) as info:
        read_image(p)
    assert info.value.reason == "unreadable_image" and "\n" not in str(info.value)


def test_modes(tmp_path: Path) -> None:
    p = tmp_path / "c.png"
    cv2.imwrite(str(p), np.zeros((10, 12, 3), np.uint8))
    assert read_image(p).shape == (10, 12, 3)
    assert read_image(p, "gray").shape == (10, 12)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 120), st.integers(1, 90), st.integers(0, 255), st.integers(0, 2**32 - 1))
def test_encode_png_is_lossless_and_jpeg_is_close_read_back_by_the_reader(
        w: int, h: int, level: int, seed: int) -> None:
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), np.uint8)
    assert np.array_equal(decode_image(encode_image(img, "png")), img)
    flat = np.full((h, w, 3), level, np.uint8)  # JPEG keeps a flat image within a grey level
    back = decode_image(encode_image(flat, "jpeg", 95))
    assert back.shape == flat.shape and np.abs(back.astype(int) - level).max() <= 2


def test_encode_scales_and_limits_the_width_and_says_by_how_much() -> None:
    img = np.zeros((188, 336, 3), np.uint8)
    assert decode_image(encode_image(img, "jpeg", 75, 0.5)).shape == (94, 168, 3)
    assert decode_image(encode_image(img, "jpeg", max_width=100)).shape == (56, 100, 3)
    small, s = scale_image(img, max_width=168)
    assert small.shape == (94, 168, 3) and s == 0.5
    same, s = scale_image(img, max_width=400)
    assert same is img and s == 1.0
    # quality is what JPEG spends its bytes on
    noise = np.random.default_rng(1).integers(0, 256, (188, 336, 3), np.uint8)
    assert len(encode_image(noise, "jpeg", 30)) < len(encode_image(noise, "jpeg", 95))


def test_encode_refuses_an_unknown_format() -> None:
    with pytest.raises(ImageError, match="cannot encode images as 'gif'") as err:
        encode_image(np.zeros((4, 4, 3), np.uint8), "gif")
    assert err.value.reason == "unencodable_image"
