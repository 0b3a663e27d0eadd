"""int8 ONNX (``youbotloc export MODEL --int8 --calibrate DATASET``): onnxruntime static
quantization calibrated on the dataset's own train rows, refused unless it keeps accuracy.

The steps, each below with its inputs and outputs named:

1. :func:`plan_rows`: the split's train rows calibrate (``export.calibration_rows`` of them,
   evenly spaced); its held-out rows (select, else test) gate. The two never share a row.
2. :func:`frames_for`: those rows' frames through the model's own preprocessing
   (:func:`youbotloc.model.preprocess.preprocess`, the runtime's reference).
3. :func:`quantize_file`: the fp32 export (:func:`youbotloc.model.export.export_onnx`),
   onnxruntime's pre-processing (shape inference, BatchNorm folded into the convolutions), then
   ``quantize_static`` with the settings of the ``export:`` section.
4. :func:`score`: fp32 and int8 each against the labels of the held-out rows: mean position
   error (m) and yaw error (rad). :func:`gate` refuses the int8 model when it is worse than
   fp32 by more than ``export.max_position_loss_m`` / ``export.max_yaw_loss_deg``.
5. The int8 file is written once, atomically, with the model's metadata and the quantization
   record (:data:`youbotloc.model.io.QUANT_KEY`): nothing is written when any step refuses.

A quantized file records the source model's SHA-256 inside its quantization record and never
as :data:`~youbotloc.model.io.SOURCE_KEY`: it is another model, which the runtime runs only
when it is named (``run --model MODEL.int8.onnx``), never as "the export" of a ``.pt``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.export import ExportConfig
from youbotloc.dataset.format import Dataset
from youbotloc.errors import DatasetError, ModelError
from youbotloc.extras import require
from youbotloc.files import atomic_path, check_output
from youbotloc.geometry import position_error_m, wrap_rad
from youbotloc.images import read_image
from youbotloc.model.data import check_match
from youbotloc.model.export import INPUT_NAME, export_onnx
from youbotloc.model.io import META_KEY, QUANT_KEY, SOURCE_KEY, ModelMeta, file_sha256, read_meta
from youbotloc.model.preprocess import decode_output, preprocess

log = logging.getLogger(__name__)

#: frames per onnxruntime call while the held-out rows are scored
SCORE_BATCH = 32


@dataclass(frozen=True)
class Rows:
    """Which rows of the dataset calibrate and which gate, and from which split."""

    split: str
    calibration: np.ndarray
    held_out: np.ndarray
    held_out_role: str  # "select" or "test"


@dataclass(frozen=True)
class Errors:
    """Mean errors of one model against the labels of the held-out rows (SI units)."""

    position_m: float
    yaw_rad: float

    def as_dict(self) -> dict[str, float]:
        return {"position_m": self.position_m, "yaw_rad": self.yaw_rad}


@dataclass(frozen=True)
class QuantizeResult:
    """What ``export --int8`` wrote and measured."""

    path: Path
    rows: Rows
    fp32: Errors
    int8: Errors
    record: dict[str, Any]


def default_path(model_path: str | Path) -> Path:
    """``MODEL.int8.onnx`` beside ``MODEL`` (``models/lab.pt`` -> ``models/lab.int8.onnx``)."""
    return Path(model_path).with_suffix(".int8.onnx")


def _spaced(rows: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` of ``rows``, evenly spaced over them (all when ``n`` is 0 or more)."""
    if n <= 0 or len(rows) <= n:
        return np.asarray(rows, np.int64)
    return np.asarray(rows, np.int64)[np.unique(np.linspace(0, len(rows) - 1, n).round()
                                                .astype(np.int64))]


def plan_rows(meta: ModelMeta, ds: Dataset, cfg: ExportConfig) -> Rows:
    """The calibration rows (train) and the held-out rows (select, else test) of the split.

    Raises:
        ModelError: the split has no train rows, or no held-out rows.
    """
    split: str = cfg.split
    if split == "auto":
        trained = meta.train.get("config") or {}
        split = str(trained.get("split") or "time_block") if isinstance(trained, dict) else ""
        if split not in ("time_block", "random"):
            split = "time_block"
    sp = ds.split(split)
    if not len(sp.train):
        raise ModelError(f"{ds.root}: the {split} split has no train rows to calibrate on")
    held, role = (sp.select, "select") if len(sp.select) else (sp.test, "test")
    if not len(held):
        raise ModelError(f"{ds.root}: the {split} split has no held-out rows (select or test) "
                         "to check the int8 model on")
    cal = _spaced(sp.train, cfg.calibration_rows)
    held = _spaced(held, cfg.held_out_rows)
    assert not np.intersect1d(cal, held).size  # the split's roles are disjoint
    return Rows(split, cal, held, role)


def frames_for(ds: Dataset, rows: np.ndarray, meta: ModelMeta) -> np.ndarray:
    """The rows' frames as network inputs ``(N, 3, H, W) float32`` (the model's own
    preprocessing)."""
    w, h = meta.input_size
    out = np.empty((len(rows), 3, h, w), np.float32)
    for k, i in enumerate(rows):
        out[k] = preprocess(read_image(ds.image_path(int(i))), meta)
    return out


def truth_for(ds: Dataset, rows: np.ndarray) -> np.ndarray:
    """``(N, 3)`` labels ``x_m, y_m, yaw_rad`` of the rows."""
    lab = ds.labels
    return np.stack([lab["x_m"][rows], lab["y_m"][rows], np.deg2rad(lab["yaw_deg"][rows])],
                    axis=1).astype(np.float64)


def score(session: Any, inputs: np.ndarray, truth: np.ndarray, meta: ModelMeta) -> Errors:
    """Mean position (m) and yaw (rad) errors of an onnxruntime session on ``inputs``.

    Raises:
        ModelError: the model gives a non-finite output for a held-out row.
    """
    outs = [session.run(None, {INPUT_NAME: inputs[s:s + SCORE_BATCH]})[0]
            for s in range(0, len(inputs), SCORE_BATCH)]
    pred = decode_output(np.concatenate(outs), meta)
    if not np.isfinite(pred).all():
        raise ModelError(f"{int((~np.isfinite(pred).all(axis=1)).sum())} held-out rows give "
                         "a non-finite pose")
    pos = position_error_m(pred[:, :2], truth[:, :2])
    yaw = np.abs(wrap_rad(pred[:, 2] - truth[:, 2]))
    return Errors(float(pos.mean()), float(yaw.mean()))


def gate(fp32: Errors, int8: Errors, cfg: ExportConfig) -> None:
    """Refuse int8 errors worse than fp32's by more than the configured bounds.

    Raises:
        ModelError: one line with both errors, the difference and the bound passed.
    """
    dp = int8.position_m - fp32.position_m
    dy = int8.yaw_rad - fp32.yaw_rad
    if dp > cfg.max_position_loss_m:
        raise ModelError(f"int8 mean position error {int8.position_m:.4f} m is "
                         f"{dp:.4f} m worse than fp32's {fp32.position_m:.4f} m (bound "
                         f"export.max_position_loss_m = {cfg.max_position_loss_m:g}): not "
                         "written")
    if dy > math.radians(cfg.max_yaw_loss_deg):
        raise ModelError(f"int8 mean yaw error {math.degrees(int8.yaw_rad):.3f} deg is "
                         f"{math.degrees(dy):.3f} deg worse than fp32's "
                         f"{math.degrees(fp32.yaw_rad):.3f} deg (bound "
                         f"export.max_yaw_loss_deg = {cfg.max_yaw_loss_deg:g}): not written")


def quantize_file(model_path: Path, work: Path, calibration: np.ndarray,
                  cfg: ExportConfig) -> tuple[Path, Path]:
    """The fp32 export of ``model_path`` and its int8 quantization, both under ``work``:
    ``(fp32.onnx, int8.onnx)``."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    fp32 = export_onnx(model_path, work / "fp32.onnx", opset=cfg.opset, check=cfg.check,
                       atol=cfg.atol).path
    pre, int8 = work / "pre.onnx", work / "int8.onnx"
    method = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
              "percentile": CalibrationMethod.Percentile}[cfg.calibration_method]

    class Reader(CalibrationDataReader):  # type: ignore[misc]
        """One preprocessed calibration frame at a time."""

        def __init__(self) -> None:
            self._it: Iterator[np.ndarray] = iter(calibration)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self._it, None)
            return None if x is None else {INPUT_NAME: x[None]}

    reader = Reader()
    try:
        quant_pre_process(str(fp32), str(pre))
        quantize_static(str(pre), str(int8), reader,
                        quant_format=(QuantFormat.QDQ if cfg.quant_format == "qdq"
                                      else QuantFormat.QOperator),
                        per_channel=cfg.per_channel, reduce_range=cfg.reduce_range,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        op_types_to_quantize=list(cfg.quantize_ops),
                        calibrate_method=method)
    except Exception as err:  # onnxruntime's quantizer raises many kinds
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ModelError(f"{model_path}: int8 quantization failed: {first}") from err
    return fp32, int8


def _session(path: Path) -> Any:
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _frames_sha256(ds: Dataset, rows: np.ndarray) -> str:
    """One SHA-256 over the rows' frame hashes, in row order: which frames calibrated."""
    h = ds.frame_hashes()
    return hashlib.sha256("\n".join(str(h[int(i)]) for i in rows).encode()).hexdigest()


def _record(model_sha: str, ds: Dataset, dataset: Path, rows: Rows, fp32: Errors,
            int8: Errors, cfg: ExportConfig) -> dict[str, Any]:
    import onnxruntime as ort
    return {
        "precision": "int8", "format": cfg.quant_format, "weights": "int8",
        "activations": "uint8", "per_channel": cfg.per_channel,
        "reduce_range": cfg.reduce_range, "ops": list(cfg.quantize_ops),
        "source_sha256": model_sha, "onnxruntime": ort.__version__,
        "calibration": {"rows": len(rows.calibration), "role": "train", "split": rows.split,
                        "method": cfg.calibration_method, "dataset": str(dataset),
                        "dataset_manifest_sha256": ds.manifest_hash,
                        "frames_sha256": _frames_sha256(ds, rows.calibration),
                        "row_indices": [int(i) for i in rows.calibration]},
        "held_out": {"rows": len(rows.held_out), "role": rows.held_out_role,
                     "split": rows.split, "fp32": fp32.as_dict(), "int8": int8.as_dict(),
                     "max_position_loss_m": cfg.max_position_loss_m,
                     "max_yaw_loss_rad": math.radians(cfg.max_yaw_loss_deg)},
    }


def _finish(int8: Path, tmp: Path, meta: ModelMeta, record: dict[str, Any]) -> None:
    """``int8`` with youbotloc's metadata and the quantization record, saved to ``tmp``."""
    import onnx
    proto = onnx.load(str(int8))
    del proto.metadata_props[:]
    for key, value in ((META_KEY, meta.to_json()), (QUANT_KEY, json.dumps(record,
                                                                          sort_keys=True))):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    assert SOURCE_KEY not in {p.key for p in proto.metadata_props}
    proto.producer_name = "youbotloc"
    onnx.checker.check_model(proto)
    onnx.save(proto, str(tmp))


def quantize_for_timing(model_path: str | Path, out: str | Path, inputs: np.ndarray,
                        cfg: ExportConfig | None = None) -> Path:
    """An int8 file of ``model_path`` calibrated on ``inputs`` (preprocessed ``(N, 3, H, W)``
    frames, e.g. generated ones), with no held-out check: for benchmarks, whose speed does not
    depend on what calibrated them. Its record says so (``calibration.role``: ``timing``)."""
    cfg = cfg or ExportConfig()
    model_path, out = Path(model_path), Path(out)
    meta = read_meta(model_path)
    with tempfile.TemporaryDirectory(prefix="youbotloc-int8-") as d:
        _, int8 = quantize_file(model_path, Path(d), inputs, cfg)
        record = {"precision": "int8", "format": cfg.quant_format,
                  "source_sha256": file_sha256(model_path),
                  "calibration": {"rows": len(inputs), "role": "timing",
                                  "method": cfg.calibration_method}}
        with atomic_path(out) as tmp:
            _finish(int8, tmp, meta, record)
    return out


def quantize_onnx(model_path: str | Path, dataset: str | Path, out: str | Path | None = None,
                  cfg: ExportConfig | None = None, *, overwrite: bool = False
                  ) -> QuantizeResult:
    """Write the int8 ONNX of ``model_path`` (.pt), calibrated on ``dataset``'s train rows
    and checked on its held-out rows (see the module's steps).

    Args:
        out: the int8 file (default :func:`default_path`).
        cfg: the ``export:`` settings (default: their defaults).
        overwrite: replace an existing ``out``.

    Raises:
        PluginError: torch, onnx or onnxruntime is not installed.
        ModelError: a bad model, a dataset the model does not fit or without train or held-out
            rows, a quantization that fails, or an int8 model worse than fp32 beyond the bounds.
        DatasetError: the dataset is missing or malformed.
    """
    require(["torch", "onnx", "onnxruntime"], "export --int8")  # before any work
    cfg = cfg or ExportConfig()
    model_path = Path(model_path)
    out_path = Path(out) if out is not None else default_path(model_path)
    if out_path.exists() and not overwrite:
        raise ModelError(f"{out_path}: already exists (pass --overwrite to replace it)")
    check_output(out_path, what="the int8 ONNX file", error=ModelError)
    if model_path.suffix.lower() == ".onnx":
        raise ModelError(f"{model_path}: --int8 quantizes a torch model file (.pt), the one "
                         "the ONNX was exported from")
    sha = file_sha256(model_path)
    meta = read_meta(model_path)
    ds = Dataset.open(dataset)
    check_match(meta, ds)
    rows = plan_rows(meta, ds, cfg)
    try:
        calibration = frames_for(ds, rows.calibration, meta)
        held = frames_for(ds, rows.held_out, meta)
    except DatasetError as err:
        raise DatasetError(f"{err} (while reading the rows to calibrate and check on)") from err
    truth = truth_for(ds, rows.held_out)
    with tempfile.TemporaryDirectory(prefix="youbotloc-int8-") as d:
        fp32_path, int8_path = quantize_file(model_path, Path(d), calibration, cfg)
        fp32 = score(_session(fp32_path), held, truth, meta)
        try:
            int8 = score(_session(int8_path), held, truth, meta)
        except ModelError:
            raise
        except Exception as err:  # onnxruntime's own errors for a graph it cannot run
            raise ModelError(f"onnxruntime cannot run the int8 model: {err}") from err
        log.debug("held-out %s rows (%d): fp32 %.4f m %.3f deg, int8 %.4f m %.3f deg",
                 rows.held_out_role, len(rows.held_out), fp32.position_m,
                 math.degrees(fp32.yaw_rad), int8.position_m, math.degrees(int8.yaw_rad))
        gate(fp32, int8, cfg)
        if file_sha256(model_path) != sha:
            raise ModelError(f"{model_path}: changed while it was being quantized: start again")
        record = _record(sha, ds, Path(dataset), rows, fp32, int8, cfg)
        try:
            with atomic_path(out_path) as tmp:
                _finish(int8_path, tmp, meta, record)
        except OSError as err:
            raise ModelError(f"{out_path}: cannot write the int8 ONNX file: "
                             f"{err.strerror or err}") from err
    return QuantizeResult(out_path, rows, fp32, int8, record)
