"""evaluate accepts an int8 ONNX file (``export --int8``) and says it is one."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("onnxruntime.quantization")

from youbotloc.config.export import ExportConfig
from youbotloc.evaluate.model import evaluate
from youbotloc.evaluate.report import format_report
from youbotloc.model.quantize import quantize_onnx


def test_evaluate_scores_an_int8_file(tiny_model: Path, tiny_dataset: Path,
                                      tmp_path: Path) -> None:
    cfg = ExportConfig(max_position_loss_m=100.0, max_yaw_loss_deg=180.0, calibration_rows=16)
    q = quantize_onnx(tiny_model, tiny_dataset, tmp_path / "m.int8.onnx", cfg)
    ev = evaluate(q.path, tiny_dataset, out_dir=tmp_path / "ev", plots=False, split="time_block")
    rep = ev.report
    assert rep["model_kind"] == "onnx" and rep["model_precision"] == "int8"
    assert rep["quantization"].startswith("int8 qdq, calibrated on 16 train rows")
    assert rep["model"]["frames"] == len(ev.rows) > 0
    assert "(cnn_bn int8)" in format_report(rep)
