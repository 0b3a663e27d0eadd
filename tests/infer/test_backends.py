"""Model backends: torch and onnxruntime on real model files, the fast preprocessor, checks."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.infer.conftest import H, W, make_model_file, value_facts
from youbotloc.errors import ModelError
from youbotloc.infer.backends import (
    MAX_POSITION_M,
    Backend,
    FastPreprocessor,
    OutputRejected,
    RuntimeModel,
    onnx_cache_path,
    open_model,
)
from youbotloc.model.io import META_KEY, SOURCE_KEY, ModelMeta, read_meta, read_onnx
from youbotloc.model.preprocess import decode_output, preprocess

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("torch")


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Each test exports into its own cache (youbotloc.files.cache_dir: $YOUBOTLOC_CACHE)."""
    monkeypatch.setenv("YOUBOTLOC_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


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
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    fast = FastPreprocessor(meta)
    out = fast.new_buffer()
    got = fast(img, out)
    assert got is out
    np.testing.assert_allclose(got[0], preprocess(img, meta), atol=2e-5)


_META: list[ModelMeta] = []


def read_meta_cached() -> ModelMeta:
    if not _META:
        import tempfile
        with tempfile.TemporaryDirectory() as d:
            _META.append(read_meta(make_model_file(Path(d) / "m.pt")))
    return _META[0]


def test_torch_backend_on_a_model_file(model_pt: Path) -> None:
    m = open_model(model_pt, backend="torch", device="cpu")
    assert m.backend.name == "torch" and m.backend.device == "cpu"
    assert (m.meta.input_width, m.meta.input_height) == (64, 36)
    assert m.sha256 == hashlib.sha256(model_pt.read_bytes()).hexdigest()
    assert m.short_hash == m.sha256[:12] and m.run_path == model_pt
    import torch

    from youbotloc.model.io import load_model
    ref = load_model(model_pt)
    for img in frames(3):
        x, y, yaw = m.predict(img)
        with torch.no_grad():
            out = ref.module(torch.from_numpy(preprocess(img, ref.meta))[None]).numpy()
        ex = decode_output(out, ref.meta)[0]
        assert np.allclose((x, y, yaw), ex, atol=1e-5)


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()  # independent of file_sha256


def test_onnxruntime_matches_torch_and_reads_the_meta(model_pt: Path, tmp_path: Path,
                                                      _own_cache: Path) -> None:
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    m_t = open_model(pt, backend="torch", device="cpu")
    m_o = open_model(pt, backend="onnxruntime", device="cpu")  # exported into the cache
    cached = _own_cache / "onnx" / f"{sha(pt)}.onnx"
    assert m_o.backend.name == "onnxruntime" and m_o.run_path == cached
    assert not (tmp_path / "m.onnx").exists()  # the model's folder is left alone
    info = read_onnx(cached)
    assert info.meta.input_width == 64 and info.source_sha256 == sha(pt) == m_o.sha256
    for img in frames(3, 1):
        assert np.allclose(m_t.predict(img), m_o.predict(img), atol=1e-4)
    # the ONNX file alone works too, and auto picks onnxruntime
    direct = open_model(cached)
    assert direct.backend.name == "onnxruntime" and direct.meta.camera["width"] == W
    assert direct.sha256 == sha(cached)
    again = open_model(pt)
    assert again.backend.name == "onnxruntime" and again.run_path == cached  # reused
    # its intra-op threads wait for work blocked, not spinning (CPU for the other threads)
    opts = again.backend.session.get_session_options()  # type: ignore[attr-defined]
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"


def _predicts_like_torch(m: RuntimeModel, pt: Path) -> bool:
    ref = open_model(pt, backend="torch", device="cpu")
    img = frames(1, 7)[0]
    return bool(np.allclose(m.predict(img), ref.predict(img), atol=1e-3))


def test_a_replaced_model_with_an_older_mtime_never_runs_the_old_export(
        tmp_path: Path) -> None:
    """cp -p / rsync -a keep an older mtime; the stale export must not run."""
    d = tmp_path / "models"
    d.mkdir()
    make_model_file(d / "model.pt", seed=1)
    from youbotloc.model.export import export_onnx
    export_onnx(d / "model.pt", d / "model.onnx")  # a matching export beside it: reused
    first = open_model(d / "model.pt", backend="onnxruntime", device="cpu")
    assert first.run_path == d / "model.onnx"
    new = make_model_file(tmp_path / "new.pt", seed=2)
    shutil.copy2(new, d / "model.pt")
    old = time.time() - 3600
    os.utime(d / "model.pt", (old, old))
    os.utime(d / "model.onnx", (time.time(), time.time()))  # the stale one looks newer
    m = open_model(d / "model.pt", backend="onnxruntime", device="cpu")
    assert m.run_path == onnx_cache_path(sha(new)) and m.sha256 == sha(new)
    assert _predicts_like_torch(m, d / "model.pt")
    assert read_onnx(d / "model.onnx").source_sha256 != sha(new)  # left as it was


def test_two_models_of_the_same_name_get_their_own_exports(tmp_path: Path,
                                                          _own_cache: Path) -> None:
    """Two folders holding a model.pt each used to share one cache file."""
    paths = []
    for i in (1, 2):
        (tmp_path / f"ro{i}").mkdir()
        paths.append(make_model_file(tmp_path / f"ro{i}" / "model.pt", seed=10 + i))
    models = [open_model(p, backend="onnxruntime", device="cpu") for p in paths]
    assert models[0].run_path != models[1].run_path
    assert {q.name for q in (_own_cache / "onnx").iterdir()} == \
        {f"{sha(p)}.onnx" for p in paths}
    for m, p in zip(models, paths):
        assert _predicts_like_torch(m, p)
    assert not _predicts_like_torch(models[0], paths[1])  # the two really differ


def test_an_onnx_beside_the_model_without_its_hash_is_not_trusted(
        model_pt: Path, tmp_path: Path) -> None:
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    stale = tmp_path / "m.onnx"
    stale.write_bytes(b"old junk")
    os.utime(stale, (time.time() + 100, time.time() + 100))
    m = open_model(pt, backend="onnxruntime", device="cpu")
    assert m.run_path == onnx_cache_path(sha(pt)) and stale.read_bytes() == b"old junk"


def test_a_corrupt_cached_export_is_exported_again(model_pt: Path, tmp_path: Path) -> None:
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    target = onnx_cache_path(sha(pt))
    target.parent.mkdir(parents=True)
    target.write_bytes(b"truncated")
    m = open_model(pt, backend="onnxruntime", device="cpu")
    assert m.run_path == target and read_onnx(target).source_sha256 == sha(pt)


def test_the_model_hash_is_logged(model_pt: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, "youbotloc.infer.backends"):
        m = open_model(model_pt, device="cpu")
    line = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("model "))
    assert str(model_pt) in line and sha(model_pt) in line and str(m.run_path) in line


def test_model_errors(tmp_path: Path, model_pt: Path) -> None:
    with pytest.raises(ModelError, match="model file not found"):
        open_model(tmp_path / "nope.pt")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    with pytest.raises(ModelError, match="not a readable ONNX file"):
        open_model(bad)
    with pytest.raises(ModelError, match="needs --backend onnxruntime"):
        open_model(bad, backend="torch")


# -- files that run refuses (doctor calls open_model too: tests/infer/test_doctor_model.py) --

@pytest.fixture(scope="module")
def good_onnx(model_pt: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from youbotloc.model.export import export_onnx
    return export_onnx(model_pt, tmp_path_factory.mktemp("onnx") / "good.onnx").path


def onnx_with_meta(good: Path, out: Path, **changes: object) -> Path:
    proto = onnx.load(str(good))
    for e in proto.metadata_props:
        if e.key == META_KEY:
            e.value = json.dumps({**json.loads(e.value), **changes})
    onnx.save(proto, str(out))
    return out


def onnx_with_escaping_data(good: Path, folder: Path) -> Path:
    """An ONNX file whose first weight is read from ``../escape.bin``."""
    from onnx.external_data_helper import set_external_data
    proto = onnx.load(str(good))
    t = proto.graph.initializer[0]
    (folder / "escape.bin").write_bytes(onnx.numpy_helper.to_array(t).tobytes())
    set_external_data(t, location="../escape.bin")
    t.ClearField("raw_data")
    t.data_location = onnx.TensorProto.EXTERNAL
    (folder / "sub").mkdir()
    onnx.save(proto, str(folder / "sub" / "escape.onnx"))
    return folder / "sub" / "escape.onnx"


BAD_META: dict[str, tuple[dict[str, object], str]] = {  # metadata change -> the refusal
    "version": ({"version": 999}, "newer than this youbotloc reads"),
    "format": ({"format": "not-youbotloc"}, "not a youbotloc model"),
    "label_frame": ({"label_frame": "moon"}, "unknown label_frame 'moon'"),
    "yaw_encoding": ({"yaw_encoding": "bogus", "version": 1}, "unknown yaw encoding"),
    "input size": ({"input_width": 128, "input_height": 72},
                   "network input 64x36 does not match its metadata 128x72"),
    "output shape": ({"yaw_encoding": "cos_sin"}, r"output has shape \(1, 3\).*needs \(1, 4\)"),
}


@pytest.mark.parametrize("case", sorted(BAD_META))
def test_run_refuses_onnx_files_with_bad_metadata(good_onnx: Path, tmp_path: Path,
                                                  case: str) -> None:
    change, msg = BAD_META[case]
    bad = onnx_with_meta(good_onnx, tmp_path / "bad.onnx", **change)
    with pytest.raises(ModelError, match=msg):
        open_model(bad, device="cpu")


def test_run_refuses_external_data_outside_the_models_folder(good_onnx: Path,
                                                             tmp_path: Path) -> None:
    bad = onnx_with_escaping_data(good_onnx, tmp_path)
    with pytest.raises(ModelError, match=r"external data from '\.\./escape\.bin', outside"):
        open_model(bad, device="cpu")


class ConstBackend(Backend):
    name = "const"

    def __init__(self, row: list[float]) -> None:
        self.row = row

    def infer(self, x: np.ndarray) -> np.ndarray:
        return np.array([self.row], np.float32)


@pytest.mark.parametrize("row,reason", [([np.nan, 0.0, 0.0], "non_finite"),
                                        ([0.0, np.inf, 0.0], "non_finite"),
                                        ([0.0, 0.0, -np.inf], "non_finite"),
                                        ([1e6, 0.0, 0.0], "absurd_position"),
                                        ([0.0, -1e6, 0.0], "absurd_position")])
def test_non_finite_or_absurd_outputs_are_rejected_and_counted(row: list[float],
                                                               reason: str) -> None:
    m = RuntimeModel(ConstBackend(row), value_facts())
    img = np.zeros((H, W, 3), np.uint8)
    for n in (1, 2):
        with pytest.raises(OutputRejected) as err:
            m.predict(img)
        assert err.value.reason == reason and m.rejected == {reason: n}
    assert isinstance(err.value, ModelError)  # uncaught, it is still one line and exit 2


def test_a_pose_at_the_absurd_limit_is_kept() -> None:
    edge = MAX_POSITION_M * 100.0  # cm
    m = RuntimeModel(ConstBackend([edge, -edge, 90.0]), value_facts())
    x, y, yaw = m.predict(np.zeros((H, W, 3), np.uint8))
    assert (x, y) == (MAX_POSITION_M, -MAX_POSITION_M) and yaw == pytest.approx(np.pi / 2)
    assert not m.rejected


def test_export_records_the_source_hash(good_onnx: Path, model_pt: Path) -> None:
    props = {e.key: e.value for e in onnx.load(str(good_onnx)).metadata_props}
    assert props[SOURCE_KEY] == sha(model_pt)
    assert read_meta(good_onnx) == read_meta(model_pt)  # the metadata itself is the same


def test_camera_mismatch_is_refused() -> None:  # ModelMeta.check_frame, used by the runtime
    f = value_facts()
    f.check_frame(W, H)
    with pytest.raises(ModelError, match=r"trained on 64x36 left frames .* gives 672x376"):
        f.check_frame(672, 376)
    loose = value_facts(camera={})
    loose.check_frame(W * 2, H * 2)  # no camera facts: only the aspect ratio is checked
    with pytest.raises(ModelError, match="aspect ratio"):
        loose.check_frame(100, 100)


def test_a_file_replaced_while_it_loads_is_refused(model_pt: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.infer import backends
    pt = tmp_path / "m.pt"
    pt.write_bytes(model_pt.read_bytes())
    other = make_model_file(tmp_path / "other.pt", seed=5)
    real = backends.load_model

    def load_then_replace(path: Path) -> object:
        got = real(path)
        shutil.copy(other, pt)  # replaced after hashing, before the check
        return got
    monkeypatch.setattr(backends, "load_model", load_then_replace)
    with pytest.raises(ModelError, match="changed while it was being loaded"):
        open_model(pt, backend="torch", device="cpu")
