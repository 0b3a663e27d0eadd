"""``youbotloc evaluate MODEL DATASET``: errors, the lookup baseline, plots and a JSON report.

The model runs on the evaluation frames (the validation rows of a split, or every frame of a
separate test dataset). Beside it, a nearest-neighbour lookup answers with the pose of the most
similar training frame: 32x24 grey thumbnails, and the model's own embeddings. If the model does
not beat the thumbnail lookup, it has learnt little more than a photo album.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.dataset.format import Dataset
from youbotloc.errors import ModelError, UsageError
from youbotloc.model.metrics import (
    lookup_baseline,
    position_error_m,
    summarise,
    thumbnails,
    unit_rows,
    yaw_error_deg,
)
from youbotloc.model.preprocess import decode_output

log = logging.getLogger(__name__)

#: allowed relative difference of aspect ratio between model input and dataset images
ASPECT_TOLERANCE = 0.02


@dataclass
class Evaluation:
    """Predictions and ground truth on the evaluation rows, plus the summary report."""

    rows: np.ndarray
    t_s: np.ndarray
    truth: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pred: np.ndarray  # (N, 3) x_m, y_m, yaw_deg
    pos_err: np.ndarray
    yaw_err: np.ndarray
    report: dict[str, Any]


def check_match(meta: Any, ds: Dataset) -> None:
    """Refuse a dataset whose camera mode/eye or image aspect differs from the model's."""
    cam = ds.camera
    for key in ("mode", "eye"):
        want, have = meta.camera.get(key), cam.get(key)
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
    """(evaluation rows, lookup database rows or None, split used)."""
    same = meta.dataset_hash == ds.manifest_hash
    if split == "auto":
        split = str(meta.train.get("config", {}).get("split", "time_block")) if same else "all"
    if split == "all":
        return np.arange(len(ds)), None, split
    sp = ds.split(split)
    trained_split = meta.train.get("config", {}).get("split")
    if same and trained_split and trained_split != split:
        log.warning("model was trained on the %s split of this dataset: %s validation rows "
                    "may include frames it was trained on", trained_split, split)
    if not same:
        log.warning("model was trained on another dataset: its %s validation rows are not "
                    "necessarily unseen", split)
    return sp.test, sp.fit_rows, split


def evaluate(model_path: str | Path, dataset: str | Path, *, split: str = "auto",
             reference: str | Path | None = None, out_dir: str | Path | None = None,
             plots: bool = True, device: str = "cpu", batch: int = 64) -> Evaluation:
    """Evaluate a model file on a dataset; write ``report.json`` and plots to ``out_dir``.

    Args:
        split: ``auto`` (the split the model was trained with if the dataset is its training
            set, else ``all``), ``time_block``, ``random`` or ``all``.
        reference: with ``split=all``, a dataset whose frames form the lookup database (usually
            the training set); without one the lookup baseline is skipped.
    """
    import torch

    from youbotloc.model.data import load_frames, to_input
    from youbotloc.model.io import load_model
    from youbotloc.model.train import embed_rows

    if split not in ("auto", "all", "time_block", "random"):
        raise UsageError(f"unknown split {split!r} (auto, all, time_block, random)")
    loaded = load_model(model_path, map_location=device)
    meta, module = loaded.meta, loaded.module
    ds = Dataset.open(dataset)
    check_match(meta, ds)
    rows, db_rows, split = choose_rows(meta, ds, split)
    if len(rows) == 0:
        raise UsageError(f"{dataset}: no frames to evaluate in split {split!r}")
    w, h = meta.input_size
    frames = load_frames(ds, w, h)
    outs = []
    with torch.no_grad():
        for s in range(0, len(rows), batch):
            x = torch.from_numpy(np.ascontiguousarray(frames[rows[s:s + batch]])).to(device)
            outs.append(module(to_input(x, meta.mean, meta.std)).float().cpu().numpy())
    dec = decode_output(np.concatenate(outs), meta)
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    pred = np.stack([dec[:, 0], dec[:, 1], np.rad2deg(dec[:, 2])], axis=1)
    pe = position_error_m(pred[:, :2], truth[:, :2])
    ye = yaw_error_deg(pred[:, 2], truth[:, 2])
    report: dict[str, Any] = {
        "model_file": str(model_path), "dataset": str(dataset), "split": split,
        "architecture": meta.architecture, "yaw_encoding": meta.yaw_encoding,
        "input": [w, h], "model_trained_on_this_dataset": meta.dataset_hash == ds.manifest_hash,
        "model": summarise(pe, ye), "baselines": {}}

    db_ds, db_frames = ds, frames
    if db_rows is None and reference is not None:
        db_ds = Dataset.open(reference)
        db_frames = load_frames(db_ds, w, h)
        db_rows = np.arange(len(db_ds))
    if db_rows is not None and len(db_rows):
        dl = db_ds.labels
        db_pose = np.stack([dl["x_m"][db_rows], dl["y_m"][db_rows], dl["yaw_deg"][db_rows]], 1)
        q = thumbnails(frames[rows])
        base = lookup_baseline(thumbnails(db_frames[db_rows]), db_pose, q)
        report["baselines"]["lookup_thumbnails_32x24"] = summarise(
            position_error_m(base[:, :2], truth[:, :2]), yaw_error_deg(base[:, 2], truth[:, 2]))
        fq = unit_rows(embed_rows(module, frames, rows, meta.mean, meta.std, device))
        fdb = unit_rows(embed_rows(module, db_frames, db_rows, meta.mean, meta.std, device))
        fb = lookup_baseline(fdb, db_pose, fq)
        report["baselines"]["lookup_model_features"] = summarise(
            position_error_m(fb[:, :2], truth[:, :2]), yaw_error_deg(fb[:, 2], truth[:, 2]))
        lk = report["baselines"]["lookup_thumbnails_32x24"]["position_m"]["mean"]
        report["model_vs_lookup_position"] = float(lk / max(report["model"]["position_m"]["mean"],
                                                            1e-9))
    t_s = (lab["t_ns"][rows] - lab["t_ns"].min()) / 1e9
    ev = Evaluation(rows, t_s, truth, pred, pe, ye, report)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / "report.json.tmp"
        tmp.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, out / "report.json")
        _write_predictions(ev, ds, out / "predictions.csv")
        if plots:
            write_plots(ev, out)
    return ev


def _write_predictions(ev: Evaluation, ds: Dataset, path: Path) -> None:
    import csv
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["row", "image", "t_s", "x_m", "y_m", "yaw_deg", "pred_x_m", "pred_y_m",
                    "pred_yaw_deg", "pos_err_m", "yaw_err_deg"])
        for i, r in enumerate(ev.rows):
            w.writerow([int(r), ds.labels["image"][r], f"{ev.t_s[i]:.3f}",
                        *(f"{v:.4f}" for v in ev.truth[i]), *(f"{v:.4f}" for v in ev.pred[i]),
                        f"{ev.pos_err[i]:.4f}", f"{ev.yaw_err[i]:.3f}"])


def write_plots(ev: Evaluation, out: Path) -> list[Path]:
    """trajectory.png, error_hist.png, error_time.png, error_floor.png in ``out``."""
    import matplotlib
    matplotlib.use("Agg")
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

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.hist(ev.pos_err, bins=40)
    a.set_xlabel("position error (m)")
    b.hist(ev.yaw_err, bins=40, color="C1")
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
    """A few human-readable lines of a report."""
    def line(name: str, s: dict[str, Any]) -> str:
        p, y = s["position_m"], s["yaw_deg"]
        return (f"{name:<28} pos mean {p['mean']:.3f} m  median {p['median']:.3f}  "
                f"p90 {p['p90']:.3f}  |  yaw mean {y['mean']:.2f} deg  median {y['median']:.2f}"
                f"  p90 {y['p90']:.2f}  |  <=5cm/2deg {100 * s['within_5cm_2deg']:.0f}%  "
                f"<=10cm/5deg {100 * s['within_10cm_5deg']:.0f}%")
    out = [f"{rep['model']['frames']} frames, split {rep['split']}",
           line(f"model ({rep['architecture']})", rep["model"])]
    for k, v in rep["baselines"].items():
        out.append(line(k, v))
    if "model_vs_lookup_position" in rep:
        r = rep["model_vs_lookup_position"]
        out.append(f"model position error is {r:.2f}x better than the thumbnail lookup"
                   if r >= 1 else f"model is WORSE than the thumbnail lookup ({1 / r:.2f}x)")
    return "\n".join(out)
