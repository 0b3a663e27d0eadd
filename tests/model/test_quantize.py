"""int8 quantization (``export --int8 --calibrate``): near fp32 within the quantization step on
held-out rows, the accuracy gate, the metadata, and the bad inputs (nothing written)."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnxruntime.quantization")

from onnx import numpy_helper  # noqa: E402

from youbotloc.cli import main  # noqa: E402
from youbotloc.config.export import ExportConfig  # noqa: E402
from youbotloc.dataset.format import Dataset  # noqa: E402
from youbotloc.errors import DatasetError, ModelError, PluginError  # noqa: E402
from youbotloc.model.export import INPUT_NAME, export_onnx  # noqa: E402
from youbotloc.model.io import QUANT_KEY, SOURCE_KEY, read_meta, read_onnx  # noqa: E402
from youbotloc.model.quantize import (  # noqa: E402
    Errors,
    QuantizeResult,
    default_path,
    frames_for,
    gate,
    quantize_onnx,
)

#: generous bounds: the tests that need the gate open (the tiny model's errors are large)
OPEN = ExportConfig(max_position_loss_m=100.0, max_yaw_loss_deg=180.0)


@pytest.fixture(scope="module")
def int8(tiny_model: Path, tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory
         ) -> QuantizeResult:
    out = tmp_path_factory.mktemp("int8") / "tiny.int8.onnx"
    return quantize_onnx(tiny_model, tiny_dataset, out, OPEN)


def _props(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False)
            .metadata_props}


def _output_step(path: Path) -> np.ndarray:
    """The int8 graph's quantization step of the network output, per output column: the scale
    of its last DequantizeLinear (the output layer's) times the label scale after it."""
    proto = onnx.load(str(path))
    inits = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    last_dq = [n for n in proto.graph.node if n.op_type == "DequantizeLinear"][-1]
    consumers = [n for n in proto.graph.node if last_dq.output[0] in n.input]
    assert [n.op_type for n in consumers] == ["Mul"]  # the label scale (cnn_bn's out_scale)
    label_scale = next(inits[i] for i in consumers[0].input if i in inits)
    return float(inits[last_dq.input[1]]) * np.abs(label_scale)


def test_int8_stays_within_the_quantization_step_of_fp32(int8: QuantizeResult,
                                                         tiny_model: Path, tiny_dataset: Path,
                                                         tmp_path: Path) -> None:
    meta = read_meta(tiny_model)
    x = frames_for(Dataset.open(tiny_dataset), int8.rows.held_out, meta)
    fp32 = export_onnx(tiny_model, tmp_path / "fp32.onnx").path
    a = ort.InferenceSession(str(fp32)).run(None, {INPUT_NAME: x})[0]
    b = ort.InferenceSession(str(int8.path)).run(None, {INPUT_NAME: x})[0]
    step = _output_step(int8.path)
    # rounding the output alone is half a step at most (a quarter on average); the layers
    # before it add their own rounding of about the same size: 2 steps at most, 1 on average
    diff = np.abs(a - b)
    assert (diff.max(axis=0) <= 2 * step).all(), (diff.max(axis=0), step)
    assert (diff.mean(axis=0) <= step).all(), (diff.mean(axis=0), step)
    assert not np.allclose(a, b)  # it is quantized: not the fp32 graph again


def test_rows_calibrate_on_train_and_check_on_held_out(int8: QuantizeResult,
                                                       tiny_dataset: Path) -> None:
    sp = Dataset.open(tiny_dataset).split("time_block")  # tiny_model trained on time_block
    r = int8.rows
    assert r.split == "time_block" and r.held_out_role == "select"
    assert len(r.calibration) == min(64, len(sp.train)) == 64
    assert set(r.calibration.tolist()) <= set(sp.train.tolist())
    assert r.held_out.tolist() == sp.select.tolist()
    assert not set(r.calibration.tolist()) & set(r.held_out.tolist())
    # evenly spaced: the first and the last train row, steps within one of each other
    assert r.calibration[0] == sp.train[0] and r.calibration[-1] == sp.train[-1]


def test_metadata_records_the_quantization(int8: QuantizeResult, tiny_model: Path,
                                           tiny_dataset: Path) -> None:
    props = _props(int8.path)
    assert SOURCE_KEY not in props  # another model: never "the export" of the .pt
    info = read_onnx(int8.path)
    assert info.meta == read_meta(tiny_model) and info.source_sha256 is None
    q = info.quantization
    assert q is not None and q.precision == "int8" and q.format == "qdq"
    rec = json.loads(props[QUANT_KEY])
    assert rec["source_sha256"] == hashlib.sha256(tiny_model.read_bytes()).hexdigest()
    cal = rec["calibration"]
    manifest = (tiny_dataset / "manifest.json").read_bytes()
    assert cal["dataset_manifest_sha256"] == hashlib.sha256(manifest).hexdigest()
    assert cal["rows"] == 64 and cal["role"] == "train" and cal["method"] == "minmax"
    frames = [hashlib.sha256((tiny_dataset / Dataset.open(tiny_dataset).labels["image"][i])
                             .read_bytes()).hexdigest() for i in cal["row_indices"]]
    assert cal["frames_sha256"] == hashlib.sha256("\n".join(frames).encode()).hexdigest()
    held = rec["held_out"]
    assert held["rows"] == len(int8.rows.held_out) and held["role"] == "select"
    assert held["fp32"]["position_m"] == pytest.approx(int8.fp32.position_m)
    assert held["int8"]["yaw_rad"] == pytest.approx(int8.int8.yaw_rad)
    assert held["max_yaw_loss_rad"] == pytest.approx(math.pi)
    assert q.describe().startswith(f"int8 qdq, calibrated on 64 train rows of dataset "
                                   f"{cal['dataset_manifest_sha256'][:12]}")


def test_gate_bounds_each_error() -> None:
    fp32 = Errors(position_m=0.10, yaw_rad=math.radians(2.0))
    cfg = ExportConfig(max_position_loss_m=0.02, max_yaw_loss_deg=1.0)
    gate(fp32, Errors(0.119, math.radians(2.99)), cfg)  # within both
    gate(fp32, Errors(0.05, math.radians(1.0)), cfg)  # better
    with pytest.raises(ModelError, match=r"0\.0210 m worse than fp32's 0\.1000 m"):
        gate(fp32, Errors(0.121, math.radians(2.0)), cfg)
    with pytest.raises(ModelError, match=r"yaw error 3\.100 deg is 1\.100 deg worse"):
        gate(fp32, Errors(0.10, math.radians(3.1)), cfg)


def test_gate_refuses_below_the_measured_loss(int8: QuantizeResult, tiny_model: Path,
                                              tiny_dataset: Path, tmp_path: Path) -> None:
    # calibrated on one frame, the other frames' activations clip: a measurable loss
    worse = ExportConfig(**{**OPEN.__dict__, "calibration_rows": 1})
    res = quantize_onnx(tiny_model, tiny_dataset, tmp_path / "a.onnx", worse)
    dp = res.int8.position_m - res.fp32.position_m
    dy = res.int8.yaw_rad - res.fp32.yaw_rad
    if dp > 0:
        bounds = {"max_position_loss_m": dp / 2}
    elif dy > 0:
        bounds = {"max_yaw_loss_deg": math.degrees(dy) / 2}
    else:  # pragma: no cover - the CPU gives this model no loss at all
        pytest.skip("no measurable int8 loss on this CPU")
    cfg = ExportConfig(**{**worse.__dict__, **bounds})
    out = tmp_path / "b.onnx"
    with pytest.raises(ModelError, match="worse than fp32's .*not written"):
        quantize_onnx(tiny_model, tiny_dataset, out, cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.onnx"]


def test_cli_writes_prints_and_refuses(tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "m.pt"
    shutil.copyfile(tiny_model, model)
    assert main(["export", str(model), "--int8", "--calibrate", str(tiny_dataset),
                 "--max-position-loss-m", "100", "--max-yaw-loss-deg", "180",
                 "--calibration-rows", "16"]) == 0
    out = capsys.readouterr().out
    assert default_path(model) == tmp_path / "m.int8.onnx" and default_path(model).is_file()
    assert "fp32" in out and "int8" in out and "difference" in out and "deg" in out
    q = read_onnx(default_path(model)).quantization
    assert q is not None and q.record["calibration"]["rows"] == 16
    # exists: refused without --overwrite
    assert main(["export", str(model), "--int8", "--calibrate", str(tiny_dataset)]) == 2
    err = capsys.readouterr().err.strip()
    assert "already exists" in err and "\n" not in err
    # the gate, from the command line: a zero bound the loss passes never writes
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["export", str(model), "--int8", "--calibrate", str(tiny_dataset),
                 "--onnx", str(tmp_path / "z.onnx"), "--max-position-loss-m", "0",
                 "--max-yaw-loss-deg", "0", "--calibration-rows", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "worse than fp32's" in err and "not written" in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def _bad_split(tiny_dataset: Path, tmp_path: Path, **roles: list[int]) -> Path:
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    doc = json.loads((ds / "splits" / "time_block.json").read_text())
    doc.update(roles)
    (ds / "splits" / "time_block.json").write_text(json.dumps(doc))
    return ds


def _refused(args: list[str], capsys: pytest.CaptureFixture[str], folder: Path,
             match: str) -> None:
    before = sorted(p.name for p in folder.iterdir())
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err and "Traceback" not in err, err
    assert sorted(p.name for p in folder.iterdir()) == before


def test_bad_inputs_one_line_exit_2_nothing_written(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    target = str(out / "m.int8.onnx")
    base = ["export", str(tiny_model), "--int8", "--onnx", target, "--calibrate"]
    _refused(base + [str(tmp_path / "nowhere")], capsys, out, "not a youbotloc dataset")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "manifest.json").write_text("{not json")
    _refused(base + [str(junk)], capsys, out, "corrupt manifest")
    no_train = _bad_split(tiny_dataset, tmp_path / "a", train=[])
    _refused(base + [str(no_train)], capsys, out, "no train rows")
    no_held = _bad_split(tiny_dataset, tmp_path / "b", select=[], test=[])
    _refused(base + [str(no_held)], capsys, out, "no held-out rows")
    _refused(["export", str(tiny_model), "--int8", "--onnx", target], capsys, out,
             "--int8 needs --calibrate")
    _refused(["export", str(tiny_model), "--calibrate", str(tiny_dataset)], capsys, out,
             "--calibrate is for --int8")
    _refused(base + [str(tiny_dataset), "--calibration-rows", "0"], capsys, out,
             "--calibration-rows")
    _refused(base + [str(tiny_dataset), "--max-yaw-loss-deg", "nan"], capsys, out,
             "--max-yaw-loss-deg")


def test_without_the_onnx_extras(tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails: not installed
    with pytest.raises(PluginError, match=r"youbotloc\[onnx\]"):
        quantize_onnx(tiny_model, tiny_dataset, tmp_path / "m.onnx")
    assert not list(tmp_path.iterdir())


def test_an_onnx_file_is_not_quantized_again(int8: QuantizeResult, tiny_dataset: Path,
                                             tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="quantizes a torch model file"):
        quantize_onnx(int8.path, tiny_dataset, tmp_path / "x.onnx")
    assert not list(tmp_path.iterdir())


def test_a_missing_dataset_is_a_dataset_error(tiny_model: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a youbotloc dataset"):
        quantize_onnx(tiny_model, tmp_path / "none", tmp_path / "y.onnx")
    assert not (tmp_path / "y.onnx").exists()
