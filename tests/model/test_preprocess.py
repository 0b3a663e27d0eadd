from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.errors import ModelError
from youbotloc.geometry import wrap_rad
from youbotloc.model.io import ModelMeta
from youbotloc.model.preprocess import (
    decode_output,
    encode_labels,
    preprocess,
    preprocess_batch,
)


def meta(enc: str = "degrees", w: int = 10, h: int = 8) -> ModelMeta:
    return ModelMeta(architecture="thesis", input_width=w, input_height=h,
                     mean=(0.5, 0.25, 0.0), std=(0.5, 0.25, 1.0), yaw_encoding=enc)


def test_preprocess_resizes_swaps_channels_and_normalises() -> None:
    img = np.zeros((12, 16, 3), np.uint8)
    img[..., 0] = 255  # blue in BGR
    img[..., 2] = 51  # red
    x = preprocess(img, meta())
    assert x.shape == (3, 8, 10) and x.dtype == np.float32
    np.testing.assert_allclose(x[0], (0.2 - 0.5) / 0.5, atol=1e-6)  # R
    np.testing.assert_allclose(x[1], (0.0 - 0.25) / 0.25, atol=1e-6)  # G
    np.testing.assert_allclose(x[2], 1.0, atol=1e-6)  # B


def test_preprocess_batch_and_grey_and_bad_input() -> None:
    b = preprocess_batch([np.full((6, 8), 128, np.uint8)] * 3, meta())
    assert b.shape == (3, 3, 8, 10)
    assert preprocess_batch([], meta()).shape == (0, 3, 8, 10)
    with pytest.raises(ModelError):
        preprocess(np.zeros((6, 8, 3), np.float32), meta())
    with pytest.raises(ModelError):
        preprocess(np.zeros((6, 8, 2), np.uint8), meta())


def test_decode_units() -> None:
    out = decode_output(np.array([[150.0, -20.0, 90.0]]), meta())
    np.testing.assert_allclose(out, [[1.5, -0.2, math.pi / 2]])
    out = decode_output(np.array([[0.0, 0.0, 270.0]]), meta())
    assert out[0, 2] == pytest.approx(-math.pi / 2)
    cs = decode_output(np.array([[100.0, 0.0, 0.0, -2.0]]), meta("cos_sin"))
    assert cs[0, 2] == pytest.approx(-math.pi / 2)
    with pytest.raises(ModelError):
        decode_output(np.zeros((2, 3)), meta("cos_sin"))


def test_wrap_rad_half_open() -> None:
    assert wrap_rad(np.array([-math.pi]))[0] == pytest.approx(math.pi)
    assert wrap_rad(np.array([3 * math.pi]))[0] == pytest.approx(math.pi)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-50, 50), y=st.floats(-50, 50), yaw=st.floats(-179.99, 180.0),
       enc=st.sampled_from(["degrees", "cos_sin"]))
def test_encode_decode_round_trip(x: float, y: float, yaw: float, enc: str) -> None:
    t = encode_labels(np.array([x]), np.array([y]), np.array([yaw]), enc)
    assert t.shape == (1, 3 if enc == "degrees" else 4)
    assert t[0, 0] == pytest.approx(x * 100, rel=1e-6, abs=1e-3)
    d = decode_output(t, meta(enc))
    assert d[0, 0] == pytest.approx(x, abs=1e-5)
    assert d[0, 1] == pytest.approx(y, abs=1e-5)
    err = abs((math.degrees(d[0, 2]) - yaw + 180) % 360 - 180)
    assert err < 1e-3
