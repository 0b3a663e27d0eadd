"""evaluate's refusals and reports: models and datasets that do not match, ``--predictions``,
no NaN in the report, unwritable output, and ``--map`` (CNN, geometric, fused and lookup side by
side; a map built from a scored frame refused).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fakes.map_localizer import FakeLocalizer
from youbotloc.cli import main
from youbotloc.dataset.format import Dataset
from youbotloc.errors import UsageError
from youbotloc.evaluate.model import evaluate
from youbotloc.evaluate.report import LOOKUP_COLUMNS, MAP_COLUMNS, PREDICTION_COLUMNS, format_report
from youbotloc.localize.api import GeometricFix
from youbotloc.localize.errors import MapError
from youbotloc.types import Pose2D


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_default_folder_is_model_dot_eval_and_predictions_go_where_asked(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    import shutil
    model = tmp_path / "lab.pt"
    shutil.copy(tiny_model, model)
    pred = tmp_path / "per_frame.csv"
    assert main(["evaluate", str(model), str(tiny_dataset), "--no-plots",
                 "--predictions", str(pred)]) == 0
    assert (tmp_path / "lab.pt.eval" / "report.json").is_file()  # MODEL.eval/, as documented
    rows = _csv(pred)
    test = Dataset.open(tiny_dataset).split("time_block").test
    assert [int(r["row"]) for r in rows] == [int(i) for i in test]
    assert list(rows[0]) == [*PREDICTION_COLUMNS, *LOOKUP_COLUMNS]
    r0 = rows[0]  # errors recomputed from the CSV's own columns
    d = math.hypot(float(r0["pred_x_m"]) - float(r0["x_m"]),
                   float(r0["pred_y_m"]) - float(r0["y_m"]))
    assert float(r0["pos_err_m"]) == pytest.approx(d, abs=2e-4)
    assert "predictions: " + str(pred) in capsys.readouterr().out


def test_onnx_model_evaluates_like_its_torch_source(tiny_model: Path, tiny_dataset: Path,
                                                    tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    from youbotloc.model.export import export_onnx
    onnx = tmp_path / "tiny.onnx"
    export_onnx(tiny_model, onnx)
    a = evaluate(tiny_model, tiny_dataset, plots=False)
    b = evaluate(onnx, tiny_dataset, plots=False, out_dir=tmp_path / "e")
    assert b.report["model_kind"] == "onnx" and b.report["split"] == "time_block"
    np.testing.assert_array_equal(a.rows, b.rows)
    np.testing.assert_allclose(b.pred[:, :2], a.pred[:, :2], atol=1e-3)
    assert "lookup_thumbnails_32x24" in b.report["baselines"]
    assert "lookup_model_features" not in b.report["baselines"]  # no embeddings in ONNX


def test_non_finite_predictions_are_counted_not_averaged(tiny_model: Path, tiny_dataset: Path,
                                                         tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import youbotloc.evaluate.model as ev_mod
    real = ev_mod.decode_output

    def broken(out: np.ndarray, meta: Any) -> np.ndarray:
        res = real(out, meta)
        res[::4, 0] = np.nan
        res[1::4, 2] = np.inf
        return res
    monkeypatch.setattr(ev_mod, "decode_output", broken)
    ev = evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "e")
    text = (tmp_path / "e" / "report.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    n = len(ev.rows)
    bad = len(range(0, n, 4)) + len(range(1, n, 4))
    assert doc["not_scored"] == {"non_finite_prediction": bad}
    assert doc["model"]["frames"] == n - bad
    ok = np.isfinite(ev.pred).all(axis=1)
    assert doc["model"]["position_m"]["mean"] == pytest.approx(float(ev.pos_err[ok].mean()))
    rows = _csv(tmp_path / "e" / "predictions.csv")
    assert rows[0]["pred_x_m"] == "" and rows[0]["pos_err_m"] == ""


def test_unwritable_output_is_one_line_and_exit_2(tiny_model: Path, tiny_dataset: Path,
                                                  tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(UsageError, match="cannot write the report"):
        evaluate(tiny_model, tiny_dataset, out_dir=blocker / "eval")
    assert main(["evaluate", str(tiny_model), str(tiny_dataset), "--out",
                 str(blocker / "eval")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len([e for e in err if "error" in e]) == 1


def _plan(ds: Dataset, test: np.ndarray) -> tuple[list[GeometricFix], np.ndarray]:
    """Every third test row an accepted fix 2 cm off in x; the others rejected."""
    lab = ds.labels
    answers, accepted = [], np.zeros(len(test), bool)
    for i, r in enumerate(test):
        if i % 3 == 0:
            p = Pose2D(float(lab["x_m"][r]) + 0.02, float(lab["y_m"][r]),
                       math.radians(float(lab["yaw_deg"][r])))
            answers.append(GeometricFix(True, None, p, np.eye(3) * 1e-4, np.eye(4), 80, 120,
                                        0.8, 3, 2, 5.0))
            accepted[i] = True
        else:
            answers.append(GeometricFix(False, "too_few_inliers" if i % 3 == 1 else "ambiguous"))
    return answers, accepted


def test_map_scores_cnn_geometric_fused_and_lookup_side_by_side(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.localize.localizer import MapLocalizer
    ds = Dataset.open(tiny_dataset)
    sp = ds.split("time_block")
    answers, acc = _plan(ds, sp.test)
    fake = FakeLocalizer(sp.fit_rows, answers, ds.manifest_hash)
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: fake))
    ev = evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "e", plots=False,
                  map_path="lab.map")
    assert fake.closed and not fake.answers
    doc = json.loads((tmp_path / "e" / "report.json").read_text())
    n, k = len(sp.test), int(acc.sum())
    m = doc["methods"]
    assert set(m) == {"cnn", "geometric", "fused", "lookup"}
    assert all(m[name]["frames"] == n for name in ("cnn", "fused", "lookup"))
    assert m["geometric"]["frames"] == k
    assert m["geometric"]["position_m"]["mean"] == pytest.approx(0.02, abs=1e-9)
    assert m["geometric"]["within_5cm_5deg"] == pytest.approx(k / n)  # of all frames
    # fused: the fix where accepted (0.02 m), the CNN elsewhere
    expect = (0.02 * k + float(ev.pos_err[~acc].sum())) / n
    assert m["fused"]["position_m"]["mean"] == pytest.approx(expect)
    assert doc["map"]["rejected"] == {"too_few_inliers": len(range(1, n, 3)),
                                      "ambiguous": len(range(2, n, 3))}
    for name in ("cnn", "geometric", "fused", "lookup"):
        assert {"mean", "median", "p95"} <= set(m[name]["position_m"])
        assert "within_5cm_5deg" in m[name]
    rows = _csv(tmp_path / "e" / "predictions.csv")
    assert list(rows[0])[-len(MAP_COLUMNS):] == list(MAP_COLUMNS)
    assert [r["fused_source"] for r in rows[:3]] == ["geometric", "cnn", "cnn"]
    assert [r["geo_reason"] for r in rows[:3]] == ["", "too_few_inliers", "ambiguous"]
    assert float(rows[0]["geo_pos_err_m"]) == pytest.approx(0.02, abs=1e-4)
    table = format_report(doc)
    assert "geometric" in table and "fused" in table and "too_few_inliers" in table


def test_fallback_is_the_source_that_did_best_on_the_select_rows(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A rejected frame publishes the retrieval pose when the map's select rows measured it
    better than the CNN there, and the report says which source and why."""
    from youbotloc.localize.localizer import MapLocalizer
    ds = Dataset.open(tiny_dataset)
    sp = ds.split("time_block")
    answers, acc = _plan(ds, sp.test)
    lab = ds.labels
    # rejected answers carry a retrieval fallback 0.05 m off in y
    answers = [a if a.accepted else dataclasses.replace(
        a, fallback=Pose2D(float(lab["x_m"][r]), float(lab["y_m"][r]) + 0.05,
                           math.radians(float(lab["yaw_deg"][r]))),
        fallback_source="retrieval") for a, r in zip(answers, sp.test)]
    cal = {"status": "calibrated", "fallback": {"retrieval": {"rows": 9, "mean_m": 1e-4}}}
    fake = FakeLocalizer(sp.fit_rows, answers, ds.manifest_hash, calibration=cal)
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: fake))
    evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "e", plots=False, map_path="lab.map")
    doc = json.loads((tmp_path / "e" / "report.json").read_text())
    n, k = len(sp.test), int(acc.sum())
    assert doc["fallback"]["source"] == "retrieval"
    assert doc["fallback"]["select_mean_m"]["retrieval"] == pytest.approx(1e-4)
    assert doc["fallback"]["select_mean_m"]["cnn"] > 1e-4  # measured on the select rows
    assert doc["fallback"]["frames"] == n - k
    assert doc["fallback"]["errors"]["position_m"]["mean"] == pytest.approx(0.05, abs=1e-6)
    # published: 0.02 m where accepted, the 0.05 m retrieval pose elsewhere
    expect = (0.02 * k + 0.05 * (n - k)) / n
    assert doc["methods"]["fused"]["position_m"]["mean"] == pytest.approx(expect, abs=1e-6)
    rows = _csv(tmp_path / "e" / "predictions.csv")
    assert [r["fused_source"] for r in rows[:3]] == ["geometric", "retrieval", "retrieval"]


def test_a_map_built_from_a_test_row_is_refused(tiny_model: Path, tiny_dataset: Path,
                                                tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from youbotloc.localize.localizer import MapLocalizer
    ds = Dataset.open(tiny_dataset)
    sp = ds.split("time_block")
    leaky = FakeLocalizer(np.append(sp.fit_rows, sp.test[3]), [], ds.manifest_hash)
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: leaky))
    assert main(["evaluate", str(tiny_model), str(tiny_dataset), "--map", "lab.map",
                 "--out", str(tmp_path / "e"), "--no-plots"]) == 2
    err = [e for e in capsys.readouterr().err.strip().splitlines() if "error" in e]
    assert len(err) == 1 and f"row {int(sp.test[3])}" in err[0]
    assert not (tmp_path / "e" / "report.json").exists() and leaky.closed
    base = FakeLocalizer(sp.fit_rows, [], ds.manifest_hash, label_frame="base")
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: base))
    with pytest.raises(UsageError, match="locates the base"):
        evaluate(tiny_model, tiny_dataset, map_path="lab.map", plots=False)


def test_a_map_of_the_same_frames_is_refused_whatever_the_manifest_says(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A re-import has a new manifest (its creation time) and may have emptied or renumbered
    rows: the frames are known by their content hashes, which the map header keeps."""
    from youbotloc.localize.localizer import MapLocalizer
    ds = Dataset.open(tiny_dataset)
    sp = ds.split("time_block")
    every = FakeLocalizer(np.zeros(0, np.int64), [], "another manifest entirely")
    every.frame_hashes = ds.frame_hashes()  # a map of every frame
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: every))
    with pytest.raises(MapError, match=f"built from {len(sp.test)} of the frames"):
        evaluate(tiny_model, tiny_dataset, map_path="lab.map", plots=False)
    fit_only = FakeLocalizer(np.zeros(0, np.int64), _plan(ds, sp.test)[0], "another")
    fit_only.frame_hashes = ds.frame_hashes()[sp.fit_rows]
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: fit_only))
    evaluate(tiny_model, tiny_dataset, map_path="lab.map", plots=False)  # no overlap: scored


def test_evaluate_with_a_real_map(tmp_path: Path) -> None:
    """The whole path with mapcore's localizer: a small simulated stereo dataset, a map from
    its fit rows, a quickly trained model, and ``evaluate --map`` on the test rows."""
    from tests.conftest import tiny_config
    from youbotloc.localize.map import build_map
    from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset
    from youbotloc.model.train import train
    root = make_sim_dataset(tmp_path / "sim", SimDataSpec(
        frames=90, period_s=0.5, scale=0.5,
        split_pattern="train:10s,skip:1s,select:3s,skip:1s,test:5s,skip:1s"))
    ds = Dataset.open(root)
    sp = ds.split("time_block")
    assert len(sp.test) > 0
    build_map(ds, sp.fit_rows, tmp_path / "lab.map", split_kind="time_block")
    train(root, tmp_path / "m.pt", tiny_config(input_width=84, input_height=47, epochs=1,
                                               architecture="cnn_bn", cache=False),
          progress=False)
    ev = evaluate(tmp_path / "m.pt", root, out_dir=tmp_path / "e", plots=False,
                  map_path=tmp_path / "lab.map")
    doc = json.loads((tmp_path / "e" / "report.json").read_text())
    m = doc["map"]
    assert m["frames"] == len(sp.test) == len(ev.rows)
    assert m["accepted"] + sum(m["rejected"].values()) == m["frames"]
    assert doc["methods"]["fused"]["frames"] == len(sp.test)
    if m["accepted"]:
        assert doc["methods"]["geometric"]["position_m"]["median"] < 0.5
    if importlib.util.find_spec("foxglove") is not None:  # the views of the real map
        from tests.views.mcap_io import read_back
        got = read_back(tmp_path / "e" / "evaluation.mcap")
        assert len(got["/camera/image"]) == len(got["/localize/status"]) == len(sp.test)
        assert len(got["/map/scene"]) == len(got["/map/points"]) == 1
