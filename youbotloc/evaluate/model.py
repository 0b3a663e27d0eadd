"""``youbotloc evaluate MODEL DATASET``: errors, the lookup baseline, plots and a JSON report.

The model (a torch model file or an exported ``.onnx``) runs on the split's ``test`` rows only
(or every frame of a separate dataset). Beside it, a nearest-neighbour lookup answers with the
pose of the most similar ``fit`` frame (train + select): 32x24 grey thumbnails, and the model's
own embeddings (torch files). If the model does not beat the thumbnail lookup, it has learnt
little more than a photo album. With ``--map`` the geometric localizer and the single-frame
fusion (the geometric fix when accepted, else the CNN) are scored on the same rows.

Non-finite predictions are counted by reason, never averaged: ``report.json`` holds no NaN.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.evaluate import EvaluateConfig
from youbotloc.config.parse import replace_given
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.plot import can_plot
from youbotloc.errors import ModelError, UsageError
from youbotloc.evaluate.map import open_map, score_map
from youbotloc.evaluate.metrics import (
    lookup_baseline,
    pose_errors,
    summarise,
    thumbnails,
    unit_rows,
)
from youbotloc.evaluate.report import (
    PLOTS_NEED,
    Evaluation,
    write_json,
    write_plots,
    write_predictions,
)
from youbotloc.evaluate.views import plan_views, write_views
from youbotloc.extras import require
from youbotloc.files import check_output
from youbotloc.model.data import check_match, load_frames
from youbotloc.model.io import Quantization, load_model, read_onnx
from youbotloc.model.preprocess import decode_output, normalise_rgb

log = logging.getLogger(__name__)

def _meta_get(meta: Any, name: str, default: Any = None) -> Any:
    if isinstance(meta, dict):
        return meta.get(name, default)
    return getattr(meta, name, default)


def choose_rows(meta: Any, ds: Dataset, split: str) -> tuple[np.ndarray, np.ndarray | None, str]:
    """(evaluation rows: the split's test rows, lookup database rows: its fit rows (train +
    select), or None for ``all``; split used)."""
    train_info = _meta_get(meta, "train") or {}
    same = _meta_get(meta, "dataset_hash") == ds.manifest_hash
    trained_split = (train_info.get("config") or {}).get("split")
    if split == "auto":
        split = str(trained_split or "time_block") if same else "all"
    if split == "all":
        return np.arange(len(ds)), None, split
    sp = ds.split(split)
    if same and trained_split and trained_split != split:
        log.warning("model was trained on the %s split of this dataset: %s test rows "
                    "may include frames it was trained on", trained_split, split)
    recorded = (train_info.get("split") or {})
    if same and recorded.get("kind") == split and recorded.get("params") is not None \
            and recorded.get("params") != ds.split_params(split):
        log.warning("the dataset's %s split parameters differ from the model file's; its "
                    "test rows may include frames the model was trained on", split)
    if not same:
        log.warning("model was trained on another dataset: its %s test rows are not "
                    "necessarily unseen", split)
    return sp.test, sp.fit_rows, split


@dataclass
class _Model:
    """What evaluate needs of a model file, whatever its kind."""

    facts: Any  # the ModelMeta: input_width/height, mean, std, yaw_encoding, camera
    meta: Any
    kind: str  # "torch" or "onnx"
    infer: Callable[[np.ndarray], np.ndarray]
    embed: Callable[[np.ndarray], np.ndarray] | None
    architecture: str
    close: Callable[[], None] = lambda: None
    quantization: Quantization | None = None  # a quantized ONNX file's (export --int8)


def _open(model_path: Path, device: str) -> _Model:
    if model_path.suffix.lower() == ".onnx":
        # the offline tool runs ONNX on the CPU with onnxruntime; read_onnx checks the
        # metadata and that external data stays beside the file (as the runtime does)
        info = read_onnx(model_path)
        meta = info.meta
        try:
            import onnxruntime as ort
            sess = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
        except ImportError as err:
            raise ModelError("evaluating an ONNX file needs onnxruntime: "
                             "pip install 'youbotloc[onnx]'") from err
        except Exception as err:  # onnxruntime raises its own kinds for a broken graph
            raise ModelError(f"{model_path}: onnxruntime cannot load it: {err}") from err
        name = sess.get_inputs()[0].name

        def infer(x: np.ndarray) -> np.ndarray:
            return np.asarray(sess.run(None, {name: x.astype(np.float32)})[0])
        return _Model(meta, meta, "onnx", infer, None, meta.architecture,
                      quantization=info.quantization)
    require(["torch"], "evaluating a torch model file")  # an ONNX file needs no torch
    import torch

    loaded = load_model(model_path, map_location=device)
    module: Any = loaded.module

    def run(fn: Callable[[Any], Any]) -> Callable[[np.ndarray], np.ndarray]:
        def call(x: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return fn(torch.from_numpy(x).to(device)).float().cpu().numpy()  # type: ignore
        return call
    return _Model(loaded.meta, loaded.meta, "torch", run(module),
                  run(module.embed), loaded.meta.architecture)


def prepare_output(out: Path) -> bool:
    """Make the report folder and check a file can be written there, before any work;
    True when this call made the folder.

    Raises:
        UsageError: the folder cannot be made or written.
    """
    existed = out.exists()
    check_output(out / "report.json", what="the report (choose another --out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"{out}: cannot make the report folder ({err.strerror or err}); "
                         "choose another --out") from err
    return not existed


def _batched(fn: Callable[[np.ndarray], np.ndarray], frames: np.ndarray, rows: np.ndarray,
             facts: Any, batch: int) -> np.ndarray:
    outs = [fn(normalise_rgb(np.asarray(frames[rows[s:s + batch]]), facts.mean, facts.std))
            for s in range(0, len(rows), batch)]
    return np.concatenate(outs) if outs else np.zeros((0, 1), np.float32)


def _nonfinite(pred: np.ndarray, truth: np.ndarray) -> dict[str, int]:
    """Rows left out of the scores, by reason."""
    bad_pred = ~np.isfinite(pred).all(axis=1)
    bad_truth = ~np.isfinite(truth).all(axis=1)
    out = {"non_finite_prediction": int((bad_pred & ~bad_truth).sum()),
           "non_finite_label": int(bad_truth.sum())}
    return {k: v for k, v in out.items() if v}


def evaluate(model_path: str | Path, dataset: str | Path, config: EvaluateConfig | None = None,
             *, split: str | None = None,
             reference: str | Path | None = None, out_dir: str | Path | None = None,
             plots: bool | None = None, device: str | None = None, batch: int | None = None,
             map_path: str | Path | None = None,
             predictions: str | Path | None = None,
             localizer: Any = None, mcap: str | Path | None = None,
             viewer: Any = None) -> Evaluation:
    """Evaluate a model file on a dataset; write ``report.json`` and plots to ``out_dir``.

    Args:
        config: the ``evaluate`` settings (split, device, batch, plots; default: the section's
            defaults); ``split``, ``plots``, ``device`` and ``batch``, when given, are set over
            it.
        model_path: a torch model file or an exported ``.onnx`` (run by onnxruntime on the
            CPU, its metadata checked by :func:`youbotloc.model.io.read_onnx`).
        split: ``auto`` (the split the model was trained with if the dataset is its training
            set, else ``all``), ``time_block``, ``random`` or ``all``. A split's ``test`` rows
            are scored; its fit rows (train + select) are the lookup database.
        reference: with ``split=all``, a dataset whose frames form the lookup database (usually
            the training set); without one the lookup baseline is skipped.
        map_path: a map file: also score the geometric localizer and the single-frame fusion on
            the same rows (refused if the map was built from any of them).
        predictions: where to write the per-frame CSV (default ``out_dir/predictions.csv``).
        localizer: the :class:`~youbotloc.config.localize.LocalizerConfig` the map runs with
            (default: the config's defaults, the map's calibrated gates).
        mcap: with ``map_path``, write the views (:mod:`youbotloc.evaluate.views`) here
            (default ``out_dir/evaluation.mcap`` while ``evaluate.views`` is on).
        viewer: the :class:`~youbotloc.config.runtime.ViewerConfig` of those views (JPEG
            quality and width, trails, points, matches; default its defaults).
    """
    cfg = replace_given(config or EvaluateConfig(), split=split, plots=plots, device=device,
                        batch=batch)
    split, plots, device, batch = cfg.split, cfg.plots, cfg.device, cfg.batch
    if split not in ("auto", "all", "time_block", "random"):
        raise UsageError(f"unknown split {split!r} (auto, all, time_block, random)")
    model_path = Path(model_path)
    out = Path(out_dir) if out_dir is not None else None
    model = _open(model_path, device)  # a bad model file is refused before anything is made
    made: list[Path] = []
    pred_existed = predictions is not None and Path(predictions).exists()
    mcap_existed = mcap is not None and Path(mcap).exists()
    try:
        if out is not None and prepare_output(out):
            made.append(out)
        if predictions is not None:
            parent = Path(predictions).parent if str(Path(predictions).parent) else Path(".")
            if prepare_output(parent):
                made.append(parent)
        # before any work, not after the whole evaluation
        plots = plots and out is not None and can_plot(PLOTS_NEED)
        views = plan_views(enabled=cfg.views, map_path=map_path, out=out, mcap=mcap)
        ev = _evaluate(model, model_path, dataset, split, reference, out, plots, batch,
                       map_path, Path(predictions) if predictions is not None else None,
                       localizer, views, viewer)
        ev.views = views
        return ev
    except BaseException:
        for d in made:  # nothing half-written: a folder this run made goes with it
            shutil.rmtree(d, ignore_errors=True)
        if predictions is not None and not pred_existed:  # never a file that was there
            Path(predictions).unlink(missing_ok=True)
        if mcap is not None and not mcap_existed:
            Path(mcap).unlink(missing_ok=True)
        raise
    finally:
        model.close()


def _evaluate(model: _Model, model_path: Path, dataset: str | Path, split: str,
              reference: str | Path | None, out: Path | None, plots: bool, batch: int,
              map_path: str | Path | None, predictions: Path | None,
              loc_cfg: Any = None, views: Path | None = None,
              viewer: Any = None) -> Evaluation:
    facts, meta, quant = model.facts, model.meta, model.quantization
    ds = Dataset.open(dataset)
    check_match(facts, ds)
    rows, db_rows, split = choose_rows(meta, ds, split)
    if len(rows) == 0:
        raise UsageError(f"{dataset}: no frames to evaluate in split {split!r}")
    localizer = open_map(map_path, ds, rows, loc_cfg) if map_path is not None else None
    try:
        w, h = facts.input_width, facts.input_height
        frames = load_frames(ds, w, h)
        dec = decode_output(_batched(model.infer, frames, rows, facts, batch), facts)
        lab = ds.labels
        truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]],
                         axis=1).astype(np.float64)
        pred = np.stack([dec[:, 0], dec[:, 1], np.rad2deg(dec[:, 2])], axis=1)
        pe, ye = pose_errors(pred, truth)
        if db_rows is not None:
            db_what = f"the {len(db_rows)} fit rows (train + select) of the {split} split"
        elif reference is not None:
            db_what = f"every frame of {reference}"
        else:
            db_what = "none (pass --reference with --split all)"
        report: dict[str, Any] = {
            "model_file": str(model_path), "model_kind": model.kind, "dataset": str(dataset),
            "split": split, "architecture": model.architecture,
            "model_precision": "fp32" if quant is None else quant.precision,
            "yaw_encoding": facts.yaw_encoding, "input": [w, h],
            "model_trained_on_this_dataset": _meta_get(meta, "dataset_hash") == ds.manifest_hash,
            "scored_rows": (f"the {len(rows)} test rows of the {split} split" if split != "all"
                            else f"all {len(rows)} frames"),
            "lookup_database": db_what,
            "model": summarise(pe, ye), "baselines": {}}
        if quant is not None:
            report["quantization"] = quant.describe()
        skipped = _nonfinite(pred, truth)
        if skipped:
            report["not_scored"] = skipped
            log.warning("%s", ", ".join(f"{v} frame(s) {k.replace('_', ' ')}"
                                        for k, v in skipped.items()))
        lookup = _baselines(model, ds, frames, rows, db_rows, reference, truth, report, batch)
        ev = Evaluation(rows, (lab["t_ns"][rows] - lab["t_ns"].min()) / 1e9, truth, pred, pe, ye,
                        report, lookup=lookup)
        if localizer is not None and map_path is not None:
            sel = ds.split(split).select if split != "all" else np.zeros(0, np.int64)
            cnn_sel = None
            if sel.size:
                d = decode_output(_batched(model.infer, frames, sel, facts, batch), facts)
                cnn_sel = np.stack([d[:, 0], d[:, 1], np.rad2deg(d[:, 2])], axis=1)
            scored = score_map(localizer, ds, map_path, rows, truth, pred, report["model"],
                               report["baselines"].get("lookup_thumbnails_32x24"), sel,
                               cnn_sel)
            report.update(scored.report)
            ev.geo, ev.geo_fixes, ev.fused = scored.geo, scored.fixes, scored.fused
            if views is not None:
                write_views(views, ev, ds, localizer.geometry(), viewer)
    finally:
        if localizer is not None:
            localizer.close()
    if out is not None:
        write_json(out / "report.json", report)
        if plots:
            write_plots(ev, out)
    if out is not None or predictions is not None:
        write_predictions(ev, ds, predictions or out / "predictions.csv")  # type: ignore
    return ev


def _baselines(model: _Model, ds: Dataset, frames: np.ndarray, rows: np.ndarray,
               db_rows: np.ndarray | None, reference: str | Path | None, truth: np.ndarray,
               report: dict[str, Any], batch: int) -> np.ndarray | None:
    """The lookup baselines on the same rows (into ``report``); the thumbnail lookup's poses."""
    db_ds, db_frames = ds, frames
    if db_rows is None and reference is not None:
        db_ds = Dataset.open(reference)
        db_frames = load_frames(db_ds, model.facts.input_width, model.facts.input_height)
        db_rows = np.arange(len(db_ds))
    if db_rows is None or not len(db_rows):
        return None
    dl = db_ds.labels
    db_pose = np.stack([dl["x_m"][db_rows], dl["y_m"][db_rows], dl["yaw_deg"][db_rows]], 1)
    base = lookup_baseline(thumbnails(db_frames[db_rows]), db_pose, thumbnails(frames[rows]))
    report["baselines"]["lookup_thumbnails_32x24"] = summarise(*pose_errors(base, truth))
    if model.embed is not None:
        fq = unit_rows(_batched(model.embed, frames, rows, model.facts, batch))
        fdb = unit_rows(_batched(model.embed, db_frames, db_rows, model.facts, batch))
        fb = lookup_baseline(fdb, db_pose, fq)
        report["baselines"]["lookup_model_features"] = summarise(*pose_errors(fb, truth))
    lk = report["baselines"]["lookup_thumbnails_32x24"].get("position_m", {}).get("mean")
    mm = report["model"].get("position_m", {}).get("mean")
    if lk is not None and mm is not None:
        report["model_vs_lookup_position"] = float(lk / max(mm, 1e-9))
    return np.asarray(base, np.float64)
