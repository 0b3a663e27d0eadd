"""ONNX export of a model file, checked numerically against torch in onnxruntime.

The model's metadata travels in the ONNX file's ``metadata_props`` under ``youbotloc_meta``
(JSON), so the runtime can check input size, normalisation and camera without the ``.pt`` file;
``youbotloc_source_sha256`` names the ``.pt`` file it came from by content (SHA-256), which is
how the runtime knows an export is the one of the model it was asked to run.
The graph has one input ``image`` (N, 3, H, W) float32 with a dynamic batch axis and one output
``pose`` (N, 3|4) in label units (decode it with :func:`youbotloc.model.preprocess.decode_output`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.errors import ModelError
from youbotloc.extras import require
from youbotloc.files import atomic_path, check_output
from youbotloc.model.io import META_KEY, SOURCE_KEY, file_sha256, load_model

log = logging.getLogger(__name__)

INPUT_NAME = "image"
OUTPUT_NAME = "pose"
DEFAULT_OPSET = 17


@dataclass(frozen=True)
class ExportResult:
    """Where the ONNX file went and how closely onnxruntime reproduces torch."""

    path: Path
    max_abs_diff: float | None
    opset: int


def _write_onnx(module: Any, sample: Any, tmp: Path, opset: int, meta_json: str, sha: str,
                model_path: str | Path, onnx_path: Path) -> None:
    """Export ``module`` to ``tmp`` and record the metadata and the source's SHA-256 in it."""
    import onnx
    import torch

    try:
        with torch.no_grad():
            torch.onnx.export(module, (sample,), str(tmp), input_names=[INPUT_NAME],
                              output_names=[OUTPUT_NAME], opset_version=opset,
                              dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                              dynamo=False)
        proto = onnx.load(str(tmp))
        del proto.metadata_props[:]
        entry = proto.metadata_props.add()
        entry.key, entry.value = META_KEY, meta_json
        entry = proto.metadata_props.add()
        entry.key, entry.value = SOURCE_KEY, sha
        proto.producer_name = "youbotloc"
        onnx.checker.check_model(proto)
        onnx.save(proto, str(tmp))
    except OSError as err:
        raise ModelError(f"{onnx_path}: cannot write the ONNX file: "
                         f"{err.strerror or err}") from err
    except Exception as err:  # torch.onnx raises many kinds
        raise ModelError(f"{model_path}: ONNX export failed: {err}") from err


def export_onnx(model_path: str | Path, onnx_path: str | Path, *, opset: int = DEFAULT_OPSET,
                check: bool = True, atol: float = 1e-2, overwrite: bool = False,
                expect_sha256: str | None = None) -> ExportResult:
    """Export ``model_path`` (.pt) to ``onnx_path``; with ``check`` compare torch/onnxruntime.

    The ONNX file records the SHA-256 of ``model_path`` (``youbotloc_source_sha256``). It is
    written under a temporary name and renamed, so a reader never sees half a file.

    Args:
        atol: largest allowed absolute difference of the outputs (label units: cm / degrees).
        overwrite: replace an existing ``onnx_path``.
        expect_sha256: the caller's hash of ``model_path``: refuse if the file is not (or not
            any more) that one.

    Raises:
        ModelError: the model cannot be read or exported, it changed while being exported,
            or the outputs differ beyond ``atol``.
    """
    # every extra the export needs, before any work (the check's onnxruntime too)
    require(["torch", "onnx", *(["onnxruntime"] if check else [])], "export")
    import torch

    onnx_path = Path(onnx_path)
    if onnx_path.exists() and not overwrite:
        raise ModelError(f"{onnx_path}: already exists (pass --overwrite to replace it)")
    check_output(onnx_path, what="the ONNX file", error=ModelError)  # before the export
    sha = file_sha256(model_path)
    if expect_sha256 is not None and sha != expect_sha256:
        raise ModelError(f"{model_path}: changed before it could be exported (sha256 {sha[:12]}, "
                         f"expected {expect_sha256[:12]})")
    loaded = load_model(model_path)
    meta, module = loaded.meta, loaded.module.float().eval()
    w, h = meta.input_size
    gen = torch.Generator().manual_seed(0)
    sample = torch.randn(2, 3, h, w, generator=gen)
    diff = None
    try:
        onnx_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(onnx_path) as tmp:  # any error below removes it
            _write_onnx(module, sample, tmp, opset, meta.to_json(), sha, model_path, onnx_path)
            if check:
                try:
                    diff = compare_onnx(module, tmp, sample.numpy())
                except ModelError:
                    raise
                except Exception as err:
                    raise ModelError(f"{model_path}: onnxruntime cannot run the export: "
                                     f"{err}") from err
                if not diff <= atol:
                    raise ModelError(f"ONNX output differs from torch by {diff:.3g} (> {atol})")
            if file_sha256(model_path) != sha:
                raise ModelError(f"{model_path}: changed while it was being exported: export "
                                 "again")
    except OSError as err:
        raise ModelError(f"{onnx_path}: cannot write the ONNX file: "
                         f"{err.strerror or err}") from err
    log.info("exported %s -> %s (opset %d, max |torch - onnxruntime| = %s)", model_path,
             onnx_path, opset, "unchecked" if diff is None else f"{diff:.2e}")
    return ExportResult(onnx_path, diff, opset)


def compare_onnx(module: object, onnx_path: str | Path, batch: np.ndarray) -> float:
    """Largest absolute difference between torch ``module`` and the ONNX file on ``batch``."""
    import torch
    try:
        import onnxruntime as ort
    except ImportError as err:  # pragma: no cover
        raise ModelError("the export check needs onnxruntime: pip install 'youbotloc[onnx]'") \
            from err
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {INPUT_NAME: batch.astype(np.float32)})[0]
    with torch.no_grad():
        ref = module(torch.from_numpy(batch.astype(np.float32))).numpy()  # type: ignore[operator]
    return float(np.max(np.abs(got - ref)))
