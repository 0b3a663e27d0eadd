"""Model backends: torch and onnxruntime on real model files, the fast preprocessor, checks."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.infer.conftest import H, W, make_model_file, value_facts
from youbotloc.errors import ModelError
from youbotloc.infer.backends import (
    FastPreprocessor,
    ModelFacts,
    fallback_decode,
    open_model,
    read_onnx_meta,
)
from youbotloc.model.io import read_meta
from youbotloc.model.preprocess import decode_output, preprocess


@pytest.fixture(scope="module")
def model_pt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_model_file(tmp_path_factory.mktemp("m") / "tiny.pt")


def frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)]


@settings(max_examples=25, deadline=None)
@given(st.integers(16, 200), st.integers(16, 120), st.integers(0, 2**31))
def test_fast_preprocessing_equals_the_reference(w: int, h: int, seed: int) -> None:
    meta = read_meta_cached()
    facts = ModelFacts.from_meta(meta)
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    fast = FastPreprocessor(facts)
    out = fast.new_buffer()
    got = fast(img, out)
    assert got is out
    np.testing.assert_allclose(got[0], preprocess(img, meta), atol=2e-5)


_META: list = []


def read_meta_cached():  # type: ignore[no-untyped-def]
    if not _META:
        import tempfile
        with tempfile.TemporaryDirectory() as d:
            _META.append(read_meta(make_model_file(Path(d) / "m.pt")))
    return _META[0]


def test_mean_std_on_the_255_scale_is_understood() -> None:
    a = value_facts()
    b = ModelFacts(a.input_width, a.input_height, (127.5,) * 3, (127.5,) * 3, "degrees",
                   a.camera, None, {})
    img = np.full((H, W, 3), 255, np.uint8)
    assert np.allclose(FastPreprocessor(b)(img), 1.0)


def test_torch_backend_on_a_model_file(model_pt: Path) -> None:
    m = open_model(model_pt, backend="torch", device="cpu")
    assert m.backend.name == "torch" and m.backend.device == "cpu"
    assert (m.facts.input_width, m.facts.input_height) == (64, 36)
    import torch

    from youbotloc.model.io import load_model
    ref = load_model(model_pt)
    for img in frames(3):
        x, y, yaw = m.predict(img)
        with torch.no_grad():
            out = ref.module(torch.from_numpy(preprocess(img, ref.meta))[None]).numpy()
        ex = decode_output(out, ref.meta)[0]
        assert np.allclose((x, y, yaw), ex, atol=1e-5)


def test_onnxruntime_matches_torch_and_reads_the_meta(model_pt: Path, tmp_path: Path) -> None:
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    m_t = open_model(pt, backend="torch", device="cpu")
    m_o = open_model(pt, backend="onnxruntime", device="cpu")  # exports m.onnx beside it
    assert m_o.backend.name == "onnxruntime" and (tmp_path / "m.onnx").exists()
    assert read_onnx_meta(tmp_path / "m.onnx")["input_width"] == 64
    for img in frames(3, 1):
        assert np.allclose(m_t.predict(img), m_o.predict(img), atol=1e-4)
    # the ONNX file alone works too, and auto picks onnxruntime
    direct = open_model(tmp_path / "m.onnx")
    assert direct.backend.name == "onnxruntime" and direct.facts.camera["width"] == W
    assert open_model(pt).backend.name == "onnxruntime"


def test_a_stale_onnx_beside_the_model_is_re_exported(model_pt: Path, tmp_path: Path) -> None:
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    stale = tmp_path / "m.onnx"
    stale.write_bytes(b"old junk")
    old = time.time() - 100
    os.utime(stale, (old, old))
    m = open_model(pt, backend="onnxruntime", device="cpu")
    assert m.backend.name == "onnxruntime" and stale.stat().st_size > 100


def test_model_errors(tmp_path: Path, model_pt: Path) -> None:
    with pytest.raises(ModelError, match="model file not found"):
        open_model(tmp_path / "nope.pt")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    with pytest.raises(ModelError, match="not an ONNX model"):
        open_model(bad)
    onnx_file = tmp_path / "x.onnx"
    (tmp_path / "x.pt").write_bytes(model_pt.read_bytes())
    open_model(tmp_path / "x.pt", backend="onnxruntime", device="cpu")
    assert onnx_file.exists()
    with pytest.raises(ModelError, match="needs --backend onnxruntime"):
        open_model(onnx_file, backend="torch")


def test_camera_mismatch_is_refused() -> None:
    f = value_facts()
    f.check_frame(W, H)
    with pytest.raises(ModelError, match=r"trained on 64x36 left frames .* gives 672x376"):
        f.check_frame(672, 376)
    loose = value_facts(camera={})
    loose.check_frame(W * 2, H * 2)  # no camera facts: only the aspect ratio is checked
    with pytest.raises(ModelError, match="aspect ratio"):
        loose.check_frame(100, 100)


def test_fallback_decode_units() -> None:
    out = np.array([[150.0, -20.0, 190.0], [0.0, 0.0, -90.0]])
    got = fallback_decode(out, "degrees")
    assert np.allclose(got[0], [1.5, -0.2, np.deg2rad(190 - 360)])
    assert np.allclose(got[1, 2], -np.pi / 2)
    cs = fallback_decode(np.array([[0.0, 0.0, 0.0, 1.0]]), "cos_sin")
    assert np.allclose(cs[0, 2], np.pi / 2)
