from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.fakes.pose_images import write_dataset
from youbotloc.dataset.format import Dataset
from youbotloc.errors import DatasetError, ModelError, UsageError
from youbotloc.evaluate.model import evaluate
from youbotloc.evaluate.report import format_report


def test_report_metrics_baselines_and_plots(tiny_model: Path, tiny_dataset: Path,
                                            tmp_path: Path) -> None:
    ev = evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "eval")
    val = Dataset.open(tiny_dataset).split("time_block").test
    assert ev.report["split"] == "time_block" and len(ev.rows) == len(val)
    doc = json.loads((tmp_path / "eval" / "report.json").read_text())
    m = doc["model"]
    assert m["frames"] == len(val)
    assert m["position_m"]["mean"] == pytest.approx(float(ev.pos_err.mean()))
    assert set(m["position_m"]) == {"mean", "median", "std", "p50", "p90", "p95", "p99"}
    assert 0.0 <= m["within_5cm_2deg"] <= m["within_10cm_5deg"] <= 1.0
    assert set(doc["baselines"]) == {"lookup_thumbnails_32x24", "lookup_model_features"}
    assert doc["model_vs_lookup_position"] > 0
    for name in ("trajectory", "error_hist", "error_time", "error_floor"):
        assert (tmp_path / "eval" / f"{name}.png").stat().st_size > 1000
    lines = (tmp_path / "eval" / "predictions.csv").read_text().splitlines()
    assert len(lines) == len(val) + 1
    assert "thumbnail lookup" in format_report(doc)
    assert doc["scored_rows"] == f"the {len(val)} test rows of the time_block split"
    assert "fit rows (train + select)" in doc["lookup_database"]


def test_other_dataset_all_frames_with_reference(tiny_model: Path, tiny_dataset: Path,
                                                 tmp_path: Path) -> None:
    other = write_dataset(tmp_path / "other", n=30, width=64, height=48, seed=3, kind="smooth")
    ev = evaluate(tiny_model, other, plots=False)
    assert ev.report["split"] == "all" and len(ev.rows) == 30
    assert ev.report["baselines"] == {}
    ev = evaluate(tiny_model, other, reference=tiny_dataset, plots=False)
    assert "lookup_thumbnails_32x24" in ev.report["baselines"]
    with pytest.raises(UsageError):
        evaluate(tiny_model, other, split="nonsense")


def test_mismatched_camera_or_aspect_is_refused(tiny_model: Path, tmp_path: Path) -> None:
    zed = write_dataset(tmp_path / "zed", n=12, width=64, height=48, kind="smooth",
                        camera={"mode": "VGA", "eye": "left", "width": 672, "height": 376})
    with pytest.raises(ModelError, match="camera mode"):
        evaluate(tiny_model, zed, plots=False)
    wide = write_dataset(tmp_path / "wide", n=12, width=96, height=40, kind="smooth")
    with pytest.raises(ModelError, match="aspect"):
        evaluate(tiny_model, wide, plots=False)
    broken = tmp_path / "broken"
    shutil.copytree(wide, broken)
    (broken / "manifest.json").write_text("{")
    with pytest.raises(DatasetError, match=r"manifest.json: corrupt manifest"):
        evaluate(tiny_model, broken, plots=False)
