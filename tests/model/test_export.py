from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from youbotloc.errors import ModelError  # noqa: E402
from youbotloc.model.export import INPUT_NAME, export_onnx  # noqa: E402
from youbotloc.model.io import META_KEY, ModelMeta, load_model, read_meta, save_model  # noqa: E402
from youbotloc.model.nets import HybridNet, build  # noqa: E402
from youbotloc.model.preprocess import decode_output  # noqa: E402


def _model(tmp_path: Path, arch: str, enc: str = "degrees", size: tuple[int, int] = (64, 48),
           **params: object) -> Path:
    meta = ModelMeta(architecture=arch, input_width=size[0], input_height=size[1],
                     arch_params=params,
                     yaw_encoding=enc, camera={"mode": "sim"})
    net = build(arch, {**params, "outputs": meta.outputs}, meta.input_size)
    net.set_label_stats(torch.tensor([500.0, 150.0] + [0.0] * (meta.outputs - 2)),
                        torch.tensor([300.0, 50.0] + [90.0 if meta.outputs == 3 else 1.0]
                                     * (meta.outputs - 2)))
    if arch == "hybrid":
        assert isinstance(net, HybridNet)
        net.eval()
        with torch.no_grad():
            f = net.key(torch.randn(12, 3, size[1], size[0]))
        net.set_bank(f, torch.randn(12, meta.outputs) * 100)
        meta = ModelMeta(**{**meta.__dict__, "arch_params": {**params,
                                                             **net.arch_params_update()}})
    return save_model(tmp_path / f"{arch}.pt", net, meta)


@pytest.mark.parametrize("arch,enc,size", [("thesis", "degrees", (64, 48)),
                                           ("cnn_bn", "cos_sin", (64, 48)),
                                           ("cnn_bn", "degrees", (168, 94)),
                                           ("hybrid", "degrees", (64, 48))])
def test_export_matches_torch_and_carries_metadata(tmp_path: Path, arch: str, enc: str,
                                                   size: tuple[int, int]) -> None:
    p = _model(tmp_path, arch, enc, size)
    w, h = size
    res = export_onnx(p, tmp_path / "m.onnx")
    assert res.max_abs_diff is not None and res.max_abs_diff < 1e-2
    proto = onnx.load(str(res.path))
    props = {e.key: e.value for e in proto.metadata_props}
    meta = read_meta(p)
    assert json.loads(props[META_KEY])["architecture"] == arch
    assert read_meta(res.path) == meta
    # run it the way the runtime will: batch 1 and batch 5, then decode
    sess = ort.InferenceSession(str(res.path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).normal(size=(5, 3, h, w)).astype(np.float32)
    got = sess.run(None, {INPUT_NAME: x})[0]
    with torch.no_grad():
        ref = load_model(p).module(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-2, rtol=1e-4)
    assert sess.run(None, {INPUT_NAME: x[:1]})[0].shape == (1, meta.outputs)
    assert decode_output(got, meta).shape == (5, 3)


def test_export_refuses_overwrite_and_bad_input(tmp_path: Path) -> None:
    p = _model(tmp_path, "thesis")
    export_onnx(p, tmp_path / "m.onnx")
    with pytest.raises(ModelError, match="exists"):
        export_onnx(p, tmp_path / "m.onnx")
    export_onnx(p, tmp_path / "m.onnx", overwrite=True)
    (tmp_path / "bad.pt").write_bytes(b"junk")
    with pytest.raises(ModelError):
        export_onnx(tmp_path / "bad.pt", tmp_path / "bad.onnx")
    (tmp_path / "plain.onnx").write_bytes(b"junk")
    with pytest.raises(ModelError):
        read_meta(tmp_path / "plain.onnx")


def test_export_records_its_source_by_content_and_checks_it(tmp_path: Path) -> None:
    import hashlib

    from youbotloc.model.io import SOURCE_KEY, read_onnx
    p = _model(tmp_path, "thesis")
    want = hashlib.sha256(p.read_bytes()).hexdigest()
    res = export_onnx(p, tmp_path / "m.onnx", expect_sha256=want)
    props = {e.key: e.value for e in onnx.load(str(res.path)).metadata_props}
    assert props[SOURCE_KEY] == want == read_onnx(res.path).source_sha256
    with pytest.raises(ModelError, match="changed before it could be exported"):
        export_onnx(p, tmp_path / "n.onnx", expect_sha256="0" * 64)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["m.onnx", "thesis.pt"]


def test_export_to_an_unwritable_place_is_one_error_and_leaves_nothing(tmp_path: Path) -> None:
    p = _model(tmp_path, "thesis")
    (tmp_path / "file").write_text("")
    with pytest.raises(ModelError, match="cannot write the ONNX file"):
        export_onnx(p, tmp_path / "file" / "m.onnx")  # a file where a folder should be
    assert sorted(q.name for q in tmp_path.iterdir()) == ["file", "thesis.pt"]


@pytest.mark.parametrize("hidden", ["onnx", "onnxruntime"])
def test_export_without_its_extra_refuses_before_any_work(
        tmp_path: Path, hidden: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The export is the command's point: without onnx (to write) or onnxruntime (to check)
    it refuses in one line naming the extra, before the model is even read."""
    from youbotloc.cli import main

    src = _model(tmp_path, "thesis")
    monkeypatch.setitem(sys.modules, hidden, None)  # import HIDDEN -> ImportError
    read: list[object] = []
    monkeypatch.setattr("youbotloc.model.export.load_model", lambda *a: read.append(a))
    out = tmp_path / "m.onnx"
    assert main(["export", str(src), "--onnx", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"youbotloc export: error: export needs {hidden}, which is not installed: "
                   "pip install 'youbotloc[onnx]'"], err
    assert read == [] and not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "thesis.pt"]
    if hidden == "onnxruntime":  # --no-check needs no onnxruntime
        monkeypatch.undo()
        monkeypatch.setitem(sys.modules, "onnxruntime", None)
        assert main(["export", str(src), "--onnx", str(out), "--no-check"]) == 0
        assert out.is_file()
