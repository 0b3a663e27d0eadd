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

import json
import logging
import math
import shutil
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.evaluate import EvaluateConfig
from youbotloc.config.parse import replace_given
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.plot import require_matplotlib
from youbotloc.errors import ModelError, UsageError
from youbotloc.files import atomic_path, check_output
from youbotloc.model.metrics import (
    lookup_baseline,
    position_error_m,
    summarise,
    thumbnails,
    unit_rows,
    yaw_error_deg,
)
from youbotloc.model.preprocess import decode_output, normalise_rgb

log = logging.getLogger(__name__)

#: allowed relative difference of aspect ratio between model input and dataset images
ASPECT_TOLERANCE = 0.02

#: ``predictions.csv`` columns (see docs/model.md); ``lookup_*`` with a lookup database,
#: ``geo_*``/``fused_*`` with ``--map``. Empty cells: no value (rejected, non-finite).
PREDICTION_COLUMNS = ("row", "image", "t_s", "x_m", "y_m", "yaw_deg", "pred_x_m", "pred_y_m",
                      "pred_yaw_deg", "pos_err_m", "yaw_err_deg")
LOOKUP_COLUMNS = ("lookup_x_m", "lookup_y_m", "lookup_yaw_deg", "lookup_pos_err_m",
                  "lookup_yaw_err_deg")
MAP_COLUMNS = ("geo_accepted", "geo_reason", "geo_x_m", "geo_y_m", "geo_yaw_deg",
               "geo_pos_err_m", "geo_yaw_err_deg", "geo_inliers", "fused_source", "fused_x_m",
               "fused_y_m", "fused_yaw_deg", "fused_pos_err_m", "fused_yaw_err_deg")


@dataclass
class Evaluation:
    """Predictions and ground truth on the evaluation rows, plus the summary report.

    ``pred`` rows may be non-finite (a broken model); ``pos_err``/``yaw_err`` are then NaN and
    the report counts them. ``lookup``, ``geo`` and ``fused`` are (N, 3) poses (NaN where
    there is none) when computed.
    """

    rows: np.ndarray
    t_s: np.ndarray
    truth: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pred: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pos_err: np.ndarray
    yaw_err: np.ndarray
    report: dict[str, Any]
    lookup: np.ndarray | None = None
    geo: np.ndarray | None = None
    geo_fixes: list[Any] = field(default_factory=list)
    fused: np.ndarray | None = None


def _meta_get(meta: Any, name: str, default: Any = None) -> Any:
    if isinstance(meta, dict):
        return meta.get(name, default)
    return getattr(meta, name, default)


def check_match(meta: Any, ds: Dataset) -> None:
    """Refuse a dataset whose camera mode/eye or image aspect differs from the model's."""
    cam = ds.camera
    mcam = _meta_get(meta, "camera") or {}
    for key in ("mode", "eye"):
        want, have = mcam.get(key), cam.get(key)
        if want is not None and have is not None and str(want) != str(have):
            raise ModelError(f"model was trained on camera {key} {want!r}, dataset "
                             f"{ds.root} has {have!r}")
    dw, dh = ds.image_size
    if dw and dh:
        a_model = meta.input_width / meta.input_height
        a_data = dw / dh
        if abs(a_model - a_data) > ASPECT_TOLERANCE * a_model:
            raise ModelError(f"model input {meta.input_width}x{meta.input_height} and dataset "
                             f"images {dw}x{dh} have different aspect ratios")
        if dw < meta.input_width or dh < meta.input_height:
            log.warning("dataset images %dx%d are smaller than the model input %dx%d: upscaled",
                        dw, dh, meta.input_width, meta.input_height)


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


def _open(model_path: Path, device: str) -> _Model:
    if model_path.suffix.lower() == ".onnx":
        # the offline tool runs ONNX on the CPU with onnxruntime; read_onnx checks the
        # metadata and that external data stays beside the file (as the runtime does)
        from youbotloc.model.io import read_onnx
        meta = read_onnx(model_path).meta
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
        return _Model(meta, meta, "onnx", infer, None, meta.architecture)
    import torch

    from youbotloc.model.io import load_model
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


def _errors(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and yaw errors per row; NaN where the prediction or the truth is not finite."""
    with np.errstate(invalid="ignore"):
        return position_error_m(pred[:, :2], truth[:, :2]), yaw_error_deg(pred[:, 2],
                                                                          truth[:, 2])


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
             localizer: Any = None) -> Evaluation:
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
    try:
        if out is not None and prepare_output(out):
            made.append(out)
        if predictions is not None:
            parent = Path(predictions).parent if str(Path(predictions).parent) else Path(".")
            if prepare_output(parent):
                made.append(parent)
        if plots and out is not None:
            require_matplotlib(PLOTS_NEED)  # before any work, not after the whole evaluation
        return _evaluate(model, model_path, dataset, split, reference, out, plots, batch,
                         map_path, Path(predictions) if predictions is not None else None,
                         localizer)
    except BaseException:
        for d in made:  # nothing half-written: a folder this run made goes with it
            shutil.rmtree(d, ignore_errors=True)
        if predictions is not None and not pred_existed:  # never a file that was there
            Path(predictions).unlink(missing_ok=True)
        raise
    finally:
        model.close()


def _evaluate(model: _Model, model_path: Path, dataset: str | Path, split: str,
              reference: str | Path | None, out: Path | None, plots: bool, batch: int,
              map_path: str | Path | None, predictions: Path | None,
              loc_cfg: Any = None) -> Evaluation:
    from youbotloc.model.data import load_frames
    facts, meta = model.facts, model.meta
    ds = Dataset.open(dataset)
    check_match(facts, ds)
    rows, db_rows, split = choose_rows(meta, ds, split)
    if len(rows) == 0:
        raise UsageError(f"{dataset}: no frames to evaluate in split {split!r}")
    localizer = _open_map(map_path, ds, rows, facts, loc_cfg) if map_path is not None else None
    try:
        w, h = facts.input_width, facts.input_height
        frames = load_frames(ds, w, h)
        dec = decode_output(_batched(model.infer, frames, rows, facts, batch), facts)
        lab = ds.labels
        truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]],
                         axis=1).astype(np.float64)
        pred = np.stack([dec[:, 0], dec[:, 1], np.rad2deg(dec[:, 2])], axis=1)
        pe, ye = _errors(pred, truth)
        if db_rows is not None:
            db_what = f"the {len(db_rows)} fit rows (train + select) of the {split} split"
        elif reference is not None:
            db_what = f"every frame of {reference}"
        else:
            db_what = "none (pass --reference with --split all)"
        report: dict[str, Any] = {
            "model_file": str(model_path), "model_kind": model.kind, "dataset": str(dataset),
            "split": split, "architecture": model.architecture,
            "yaw_encoding": facts.yaw_encoding, "input": [w, h],
            "model_trained_on_this_dataset": _meta_get(meta, "dataset_hash") == ds.manifest_hash,
            "scored_rows": (f"the {len(rows)} test rows of the {split} split" if split != "all"
                            else f"all {len(rows)} frames"),
            "lookup_database": db_what,
            "model": summarise(pe, ye), "baselines": {}}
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
            _score_map(ev, localizer, ds, map_path, sel, cnn_sel)
    finally:
        if localizer is not None:
            localizer.close()
    if out is not None:
        _write_json(out / "report.json", report)
        if plots:
            write_plots(ev, out)
    if out is not None or predictions is not None:
        _write_predictions(ev, ds, predictions or out / "predictions.csv")  # type: ignore
    return ev


def _baselines(model: _Model, ds: Dataset, frames: np.ndarray, rows: np.ndarray,
               db_rows: np.ndarray | None, reference: str | Path | None, truth: np.ndarray,
               report: dict[str, Any], batch: int) -> np.ndarray | None:
    """The lookup baselines on the same rows (into ``report``); the thumbnail lookup's poses."""
    from youbotloc.model.data import load_frames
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
    report["baselines"]["lookup_thumbnails_32x24"] = summarise(*_errors(base, truth))
    if model.embed is not None:
        fq = unit_rows(_batched(model.embed, frames, rows, model.facts, batch))
        fdb = unit_rows(_batched(model.embed, db_frames, db_rows, model.facts, batch))
        fb = lookup_baseline(fdb, db_pose, fq)
        report["baselines"]["lookup_model_features"] = summarise(*_errors(fb, truth))
    lk = report["baselines"]["lookup_thumbnails_32x24"].get("position_m", {}).get("mean")
    mm = report["model"].get("position_m", {}).get("mean")
    if lk is not None and mm is not None:
        report["model_vs_lookup_position"] = float(lk / max(mm, 1e-9))
    return np.asarray(base, np.float64)


def _open_map(map_path: str | Path, ds: Dataset, rows: np.ndarray, facts: Any,
              loc_cfg: Any = None) -> Any:
    """The map's localizer, refused (one line) when it was built from any scored row or
    locates another frame than the labels."""
    from youbotloc.localize.evaluate import check_rows
    from youbotloc.localize.localizer import MapLocalizer
    loc = MapLocalizer.open(map_path, config=loc_cfg)
    try:
        # the map records the dataset rows it was built from (``rows``): none may be scored
        check_rows(loc, ds, rows)
        want = str(ds.manifest.get("label_frame") or "camera")
        if str(loc.label_frame) != want:
            raise UsageError(f"map {map_path} locates the {loc.label_frame} but the dataset's "
                             f"labels are {want} poses")
    except BaseException:
        loc.close()
        raise
    return loc


def choose_fallback(want: str, candidates: dict[str, float | None]) -> str | None:
    """The fallback source of frames without a fix: ``want`` when it is at hand, else (for
    ``auto``) the one with the smallest mean position error on the select rows
    (``candidates``: source -> that error, None where unmeasured)."""
    have = {k: v for k, v in candidates.items() if v is not None and math.isfinite(v)}
    if want == "none":
        return None
    if want != "auto":
        return want if want in candidates else None
    return min(have, key=lambda k: have[k]) if have else None


def _score_map(ev: Evaluation, localizer: Any, ds: Dataset, map_path: str | Path,
               select_rows: np.ndarray, cnn_select: np.ndarray | None) -> None:
    """Geometric fixes on the same rows, the published single-frame pose (the accepted fix,
    else the fallback chosen on the select rows) and the rejection counts, into ``ev``."""
    from youbotloc.config.parse import to_plain
    from youbotloc.localize.api import REJECT_REASONS
    from youbotloc.localize.evaluate import localize_rows
    fixes = localize_rows(localizer, ds, ev.rows)
    n = len(ev.rows)
    geo = np.full((n, 3), np.nan)
    retr = np.full((n, 3), np.nan)
    acc = np.zeros(n, bool)
    for i, f in enumerate(fixes):
        p = f.pose
        if f.accepted and p is not None and all(math.isfinite(v) for v in (p.x, p.y, p.yaw)):
            geo[i] = (p.x, p.y, math.degrees(p.yaw))
            acc[i] = True
        elif f.fallback is not None and f.fallback_source == "retrieval":
            retr[i] = (f.fallback.x, f.fallback.y, math.degrees(f.fallback.yaw))
    # the fallback: whichever source did best on the select rows
    sel_err: dict[str, float | None] = {"cnn": None, "retrieval": None}
    if cnn_select is not None and select_rows.size:
        lab = ds.labels
        t_sel = np.stack([lab["x_m"][select_rows], lab["y_m"][select_rows],
                          lab["yaw_deg"][select_rows]], axis=1)
        cp, _cy = _errors(cnn_select, t_sel)
        sel_err["cnn"] = float(np.nanmean(cp)) if np.isfinite(cp).any() else None
    fb_rec = ((localizer.calibration.get("fallback") or {}).get("retrieval") or {})
    if fb_rec.get("rows"):
        sel_err["retrieval"] = float(fb_rec["mean_m"])
    want = str(localizer.config.fallback)
    source = choose_fallback(want, sel_err)
    fb = {"cnn": ev.pred, "retrieval": retr}.get(source or "", np.full((n, 3), np.nan))
    fused = np.where(acc[:, None], geo, fb)
    reasons = Counter(str(f.reason or "non_finite") for f, a in zip(fixes, acc) if not a)
    gp, gy = _errors(geo, ev.truth)
    fp, fy = _errors(fused, ev.truth)
    bp, by = _errors(np.where(acc[:, None], np.nan, fb), ev.truth)
    r = ev.report
    r["map"] = {"file": str(map_path), "sha256": localizer.sha256,
                "frames": n, "accepted": int(acc.sum()),
                "rejected": {k: int(reasons[k]) for k in (*REJECT_REASONS,
                                                          *sorted(set(reasons) -
                                                                  set(REJECT_REASONS)))
                             if reasons.get(k)},
                "gates": to_plain(localizer.gates),
                "gates_set_by_config": localizer.config.overrides(),
                "calibration": localizer.calibration}
    r["fallback"] = {"asked": want, "source": source, "select_mean_m": sel_err,
                     "frames": int((~acc).sum()) if source else 0,
                     "errors": summarise(bp[~acc], by[~acc])}
    ok_geo = (np.where(acc, gp, np.nan), np.where(acc, gy, np.nan))
    geo_summary = summarise(gp[acc], gy[acc])
    # shares within thresholds of ALL frames: a rejected frame is not within
    for m, d in ((0.05, 2.0), (0.05, 5.0), (0.10, 5.0)):
        key = f"within_{round(m * 100)}cm_{d:g}deg"
        with np.errstate(invalid="ignore"):
            geo_summary[key] = float(np.mean((ok_geo[0] <= m) & (ok_geo[1] <= d))) if n else 0.0
    r["methods"] = {"cnn": r["model"], "geometric": geo_summary,
                    "fused": summarise(fp, fy),
                    "lookup": r["baselines"].get("lookup_thumbnails_32x24", {"frames": 0})}
    ev.geo, ev.geo_fixes, ev.fused = geo, fixes, fused


def _clean(obj: Any) -> Any:
    """JSON-safe: non-finite floats become None (the report holds no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(_clean(doc), indent=1, sort_keys=True, allow_nan=False)
                           + "\n", encoding="utf-8")
    except OSError as err:
        raise UsageError(f"{path}: cannot write ({err.strerror or err})") from err


def _fmt(v: float, digits: int) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else ""


def _write_predictions(ev: Evaluation, ds: Dataset, path: Path) -> None:
    import csv
    cols = list(PREDICTION_COLUMNS)
    if ev.lookup is not None:
        cols += LOOKUP_COLUMNS
    if ev.geo is not None:
        cols += MAP_COLUMNS

    def pose_cells(p: np.ndarray, i: int) -> list[str]:
        pe, ye = _errors(p[i:i + 1], ev.truth[i:i + 1])
        return [_fmt(p[i, 0], 4), _fmt(p[i, 1], 4), _fmt(p[i, 2], 3), _fmt(float(pe[0]), 4),
                _fmt(float(ye[0]), 3)]
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for i, r in enumerate(ev.rows):
                row = [int(r), ds.labels["image"][r], f"{ev.t_s[i]:.3f}",
                       *(_fmt(v, 4) for v in ev.truth[i]), *pose_cells(ev.pred, i)]
                if ev.lookup is not None:
                    row += pose_cells(ev.lookup, i)
                if ev.geo is not None and ev.fused is not None:
                    fx = ev.geo_fixes[i]
                    accepted = bool(np.isfinite(ev.geo[i]).all())
                    row += [int(accepted), "" if accepted else str(fx.reason or "non_finite"),
                            *pose_cells(ev.geo, i), int(fx.inliers),
                            "geometric" if accepted else (ev.report.get("fallback") or {}).get(
                                "source") or "", *pose_cells(ev.fused, i)]
                w.writerow(row)
    except OSError as err:
        raise UsageError(f"{path}: cannot write ({err.strerror or err})") from err


#: what the plots need, named in the error when matplotlib is missing
PLOTS_NEED = "evaluate's plots (--no-plots skips them)"


def write_plots(ev: Evaluation, out: Path) -> list[Path]:
    """trajectory.png, error_hist.png, error_time.png, error_floor.png in ``out``."""
    require_matplotlib(PLOTS_NEED)
    import matplotlib.pyplot as plt
    files = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        files.append(out / name)

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(ev.truth[:, 0], ev.truth[:, 1], ".", ms=2, label="ground truth")
    ax.plot(ev.pred[:, 0], ev.pred[:, 1], ".", ms=2, alpha=0.6, label="predicted")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    save(fig, "trajectory.png")

    ok = np.isfinite(ev.pos_err) & np.isfinite(ev.yaw_err)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.hist(ev.pos_err[ok], bins=40)
    a.set_xlabel("position error (m)")
    b.hist(ev.yaw_err[ok], bins=40, color="C1")
    b.set_xlabel("yaw error (deg)")
    save(fig, "error_hist.png")

    fig, a = plt.subplots(figsize=(9, 3.5))
    a.plot(ev.t_s, ev.pos_err, ".", ms=2)
    a.set_xlabel("time (s)")
    a.set_ylabel("position error (m)", color="C0")
    b = a.twinx()
    b.plot(ev.t_s, ev.yaw_err, ".", ms=2, color="C1")
    b.set_ylabel("yaw error (deg)", color="C1")
    save(fig, "error_time.png")

    fig, a = plt.subplots(figsize=(9, 4))
    sc = a.scatter(ev.truth[:, 0], ev.truth[:, 1], c=ev.pos_err, s=4, cmap="viridis")
    fig.colorbar(sc, ax=a, label="position error (m)")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x (m)")
    a.set_ylabel("y (m)")
    save(fig, "error_floor.png")
    return files


def format_report(rep: dict[str, Any]) -> str:
    """A few human-readable lines of a report; with a map, one table row per method."""
    def cell(v: Any, digits: int) -> str:
        return f"{v:.{digits}f}" if isinstance(v, (int, float)) else "-"

    def line(name: str, s: dict[str, Any]) -> str:
        if "position_m" not in s:
            return f"{name:<28} no frames scored"
        p, y = s["position_m"], s["yaw_deg"]
        return (f"{name:<28} pos mean {p['mean']:.3f} m  median {p['median']:.3f}  "
                f"p95 {p['p95']:.3f}  |  yaw mean {y['mean']:.2f} deg  median "
                f"{y['median']:.2f}  p95 {y['p95']:.2f}  |  <=5cm/5deg "
                f"{100 * s['within_5cm_5deg']:.0f}%  <=10cm/5deg "
                f"{100 * s['within_10cm_5deg']:.0f}%")
    out = [f"{rep['model'].get('frames', 0)} frames scored: {rep.get('scored_rows', '')}; "
           f"lookup database: {rep.get('lookup_database', '')}"]
    if rep.get("not_scored"):
        out.append("not scored: " + ", ".join(f"{k} {v}" for k, v in rep["not_scored"].items()))
    if "methods" in rep:
        out.append(f"{'method':<12} {'frames':>6} {'mean m':>8} {'median m':>9} {'p95 m':>7} "
                   f"{'mean deg':>9} {'median deg':>11} {'p95 deg':>8} {'<=5cm/5deg':>11}")
        for name, s in rep["methods"].items():
            p, y = s.get("position_m", {}), s.get("yaw_deg", {})
            share = s.get("within_5cm_5deg")
            out.append(f"{name:<12} {s.get('frames', 0):>6} {cell(p.get('mean'), 3):>8} "
                       f"{cell(p.get('median'), 3):>9} {cell(p.get('p95'), 3):>7} "
                       f"{cell(y.get('mean'), 2):>9} {cell(y.get('median'), 2):>11} "
                       f"{cell(y.get('p95'), 2):>8} "
                       f"{(cell(100 * share, 0) + '%') if share is not None else '-':>11}")
        m = rep["map"]
        rej = ", ".join(f"{k} {v}" for k, v in m["rejected"].items()) or "none"
        out.append(f"geometric: {m['accepted']} of {m['frames']} accepted; rejected: {rej} "
                   "(geometric errors are of accepted fixes, its shares of all frames)")
        fb = rep.get("fallback") or {}
        sel = ", ".join(f"{k} {v:.3f} m" for k, v in (fb.get("select_mean_m") or {}).items()
                        if v is not None) or "none measured"
        fe = (fb.get("errors") or {}).get("position_m") or {}
        out.append(f"fused = the fix, else the fallback {fb.get('source') or 'none'} (asked "
                   f"{fb.get('asked')}; select-row mean: {sel})"
                   + (f"; the fallback's own error on its {fb['frames']} frames: mean "
                      f"{fe['mean']:.3f} m" if fb.get("frames") and fe else ""))
        from youbotloc.localize.calibrate import describe
        out.extend(describe(m.get("calibration") or {}))
    else:
        out.append(line(f"model ({rep['architecture']})", rep["model"]))
        for k, v in rep["baselines"].items():
            out.append(line(k, v))
    if "model_vs_lookup_position" in rep:
        r = rep["model_vs_lookup_position"]
        out.append(f"model position error is {r:.2f}x better than the thumbnail lookup"
                   if r >= 1 else f"model is WORSE than the thumbnail lookup ({1 / r:.2f}x)")
    return "\n".join(out)
