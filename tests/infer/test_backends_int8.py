"""An int8 model (``export --int8``) in the runtime: run when named, named int8 in what the
runtime and doctor say, and never taken for the export of a torch file."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime.quantization")
pytest.importorskip("torch")

from youbotloc.config import loads_config
from youbotloc.config.export import ExportConfig
from youbotloc.infer.backends import onnx_cache_path, open_model
from youbotloc.infer.doctor import model_checks
from youbotloc.model.io import read_onnx
from youbotloc.model.quantize import quantize_onnx

OPEN = ExportConfig(max_position_loss_m=100.0, max_yaw_loss_deg=180.0, calibration_rows=16)


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("YOUBOTLOC_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_a_named_int8_file_runs_and_says_int8(tiny_model: Path, tiny_dataset: Path,
                                              tmp_path: Path) -> None:
    out = quantize_onnx(tiny_model, tiny_dataset, tmp_path / "m.int8.onnx", OPEN).path
    m = open_model(out)
    try:
        assert m.run_path == out and m.sha256 == _sha(out)  # pinned by its own content
        assert m.backend.precision == "int8"
        assert m.backend.describe() == "onnxruntime int8 on cpu"  # the run summary's backend
        assert "int8" in m.describe()
        assert m.quantization is not None and m.quantization.format == "qdq"
        pose = m.predict(np.full((48, 64, 3), 90, np.uint8))
        assert np.isfinite(pose).all()
    finally:
        m.close()
    cfg = loads_config(f"runtime: {{model: '{out}'}}\n")
    check = model_checks(cfg)[0]
    assert check.status == "ok" and "int8 qdq, calibrated on 16 train rows" in check.detail


def test_an_int8_sibling_is_never_taken_for_the_export(tiny_model: Path, tiny_dataset: Path,
                                                       tmp_path: Path, _own_cache: Path) -> None:
    pt = tmp_path / "m.pt"
    shutil.copyfile(tiny_model, pt)
    sibling = pt.with_suffix(".onnx")  # the name the runtime looks for beside a .pt
    quantize_onnx(pt, tiny_dataset, sibling, OPEN)
    before = _sha(sibling)
    m = open_model(pt)
    try:
        assert m.run_path == onnx_cache_path(_sha(pt)) != sibling  # exported afresh
        assert m.backend.precision == "fp32" and m.quantization is None
        assert read_onnx(onnx_cache_path(_sha(pt))).quantization is None
    finally:
        m.close()
    assert _sha(sibling) == before  # left as it was
    # an int8 file put in the cache under the torch file's hash is not used either
    shutil.copyfile(sibling, onnx_cache_path(_sha(pt)))
    m = open_model(pt)
    try:
        assert m.run_path is not None and m.quantization is None
        assert read_onnx(m.run_path).quantization is None
    finally:
        m.close()
