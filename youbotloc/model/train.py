"""The training loop behind ``youbotloc train DATASET --out MODEL``.

Adam on the mean absolute error of (x cm, y cm, yaw deg) -- the thesis's loss -- or of
(x cm, y cm, 57.3 cos, 57.3 sin) for ``yaw_encoding: cos_sin``; early stopping on the
validation loss with ``patience``; the best checkpoint is the model file. Next to it::

    MODEL            best model (youbotloc model file)
    MODEL.last.pt    resume state: weights, optimiser, epoch, RNG states, history
    MODEL.log.csv    one row per epoch
    MODEL.curves.png training and validation loss, validation position error

Runs on the CPU, on CUDA with mixed precision, and on several GPUs under ``torchrun``
(DistributedDataParallel; only rank 0 writes files).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from youbotloc.config.train import TrainConfig
from youbotloc.dataset.format import Dataset
from youbotloc.errors import DatasetError, ModelError, UsageError
from youbotloc.model.data import Augment, FrameSet, load_frames, to_input
from youbotloc.model.io import ModelMeta, save_model
from youbotloc.model.metrics import position_error_m, yaw_error_deg
from youbotloc.model.preprocess import decode_output, encode_labels

log = logging.getLogger(__name__)

#: relative decrease of the validation loss that counts as an improvement (early stopping)
MIN_DELTA = 1e-4

LOG_COLUMNS = ("epoch", "train_loss", "val_loss", "val_pos_err_m", "val_yaw_err_deg", "lr",
               "seconds", "images_per_s", "best")


@dataclass
class TrainResult:
    """What a training run produced."""

    model_path: Path
    best_epoch: int
    best_val_loss: float
    val_pos_err_m: float
    val_yaw_err_deg: float
    epochs_run: int
    stopped_early: bool
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)


def side_paths(out: Path) -> dict[str, Path]:
    """The files written beside the model file."""
    return {"last": out.with_name(out.name + ".last.pt"),
            "log": out.with_name(out.name + ".log.csv"),
            "curves": out.with_name(out.name + ".curves.png")}


def pick_device(name: str) -> Any:
    """``auto`` -> CUDA when present, else CPU; ``cuda`` without a GPU is a UsageError."""
    import torch
    if name == "cuda" and not torch.cuda.is_available():
        raise UsageError("train.device is 'cuda' but no CUDA device is available")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and "LOCAL_RANK" in os.environ:
        return torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    return torch.device(name)


def loss_weights(outputs: int) -> np.ndarray:
    """Per-output weights of the L1 loss (sum / 3): cm, cm, deg or cm, cm, cos, sin."""
    if outputs == 4:
        k = 0.5 * 180.0 / math.pi
        return np.array([1.0, 1.0, k, k], np.float32)
    return np.ones(3, np.float32)


def pose_loss(pred: Any, target: Any, weights: Any) -> Any:
    """The thesis loss: mean absolute error, summed over outputs with ``weights`` and divided
    by 3, so (x cm, y cm, yaw deg) gives the plain MAE of eq. 4.1 and cos/sin count as one yaw
    term in degree-like units. Tensors (N, k); returns a scalar tensor."""
    return ((pred - target).abs() * weights).sum(1).mean() / 3.0


def label_stats(targets: np.ndarray, outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """Output affine from training targets: x, y centred and scaled; yaw left alone."""
    off = np.zeros(outputs, np.float32)
    scale = np.ones(outputs, np.float32)
    off[:2] = targets[:, :2].mean(0)
    scale[:2] = np.maximum(targets[:, :2].std(0), 1.0)
    if outputs == 3:
        scale[2] = 90.0
    return off, scale


class _Progress:
    """A one-line progress bar on a terminal; silent otherwise (the epoch summary is logged)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()

    def update(self, epoch: int, epochs: int, done: int, total: int, loss: float) -> None:
        if not self.enabled:
            return
        width = 30
        fill = int(width * done / max(total, 1))
        sys.stderr.write(f"\repoch {epoch}/{epochs} [{'#' * fill}{'.' * (width - fill)}] "
                         f"{done}/{total} loss {loss:.3f}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()


def _ddp_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return world, rank


def _run_batches(module: Any, frames: np.ndarray, targets: np.ndarray, rows: np.ndarray,
                 mean: Any, std: Any, device: Any, batch: int) -> np.ndarray:
    """Outputs (len(rows), k) of ``module`` in eval mode."""
    import torch
    outs = []
    with torch.no_grad():
        for s in range(0, len(rows), batch):
            r = rows[s:s + batch]
            x = torch.from_numpy(np.ascontiguousarray(frames[r])).to(device)
            outs.append(module(to_input(x, mean, std)).float().cpu().numpy())
    k = targets.shape[1]
    return np.concatenate(outs) if outs else np.zeros((0, k), np.float32)


def embed_rows(module: Any, frames: np.ndarray, rows: np.ndarray, mean: Any, std: Any,
               device: Any, batch: int = 64) -> np.ndarray:
    """Embeddings (len(rows), D) from ``module.embed`` in eval mode."""
    import torch
    outs = []
    module.eval()
    with torch.no_grad():
        for s in range(0, len(rows), batch):
            x = torch.from_numpy(np.ascontiguousarray(frames[rows[s:s + batch]])).to(device)
            outs.append(module.embed(to_input(x, mean, std)).float().cpu().numpy())
    return np.concatenate(outs)


def _val_errors(pred: np.ndarray, targets: np.ndarray, meta: ModelMeta) -> tuple[float, float]:
    p = decode_output(pred, meta)
    t = decode_output(targets, meta)
    pe = position_error_m(p[:, :2], t[:, :2])
    ye = yaw_error_deg(np.rad2deg(p[:, 2]), np.rad2deg(t[:, 2]))
    return float(pe.mean()), float(ye.mean())


def _plot_curves(history: list[dict[str, float]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ep = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    a.plot(ep, [h["val_loss"] for h in history], "o-", label="validation")
    a.set_xlabel("epoch")
    a.set_ylabel("loss (mean abs. error, cm / deg)")
    a.legend()
    a.grid(alpha=0.3)
    b.plot(ep, [h["val_pos_err_m"] for h in history], "o-", color="C2")
    b.set_xlabel("epoch")
    b.set_ylabel("validation position error (m)", color="C2")
    b2 = b.twinx()
    b2.plot(ep, [h["val_yaw_err_deg"] for h in history], "s--", color="C3")
    b2.set_ylabel("validation yaw error (deg)", color="C3")
    b.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)


def _write_log(history: list[dict[str, float]], path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        w.writeheader()
        for h in history:
            w.writerow({k: h.get(k, "") for k in LOG_COLUMNS})
    os.replace(tmp, path)


def _rng_state() -> dict[str, Any]:
    import random

    import torch
    st: dict[str, Any] = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1]),
                          "python_version": random.getstate()[0]}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def _set_rng_state(st: dict[str, Any]) -> None:
    import random

    import torch
    torch.set_rng_state(st["torch"])
    random.setstate((st["python_version"], tuple(st["python"]), None))
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def train(dataset: str | Path, out: str | Path, cfg: TrainConfig, *, resume: bool = False,
          overwrite: bool = False, progress: bool = True,
          on_epoch: Callable[[dict[str, float]], None] | None = None) -> TrainResult:
    """Train a pose network on ``dataset`` and write the best model to ``out``.

    Args:
        cfg: the ``train:`` section (architecture, input size, optimiser, split, ...).
        resume: continue from ``OUT.last.pt`` (same config; ``epochs`` and ``patience`` may grow).
        overwrite: replace an existing ``out`` instead of refusing.
        on_epoch: called with each epoch's log row (tests, notebooks).

    Raises:
        DatasetError: the dataset or its split is unusable.
        ModelError / UsageError: bad architecture, existing output, nothing to resume.
    """
    import torch

    from youbotloc.model.nets import build, default_normalisation

    t_start = time.monotonic()
    out = Path(out)
    paths = side_paths(out)
    world, rank = _ddp_info()
    state: dict[str, Any] | None = None
    if resume:
        if not paths["last"].is_file():
            raise UsageError(f"{paths['last']}: nothing to resume (no training state)")
        try:
            state = torch.load(paths["last"], map_location="cpu", weights_only=True)
        except Exception as err:  # torch raises several kinds for a damaged file
            raise ModelError(f"{paths['last']}: unreadable training state: {err}") from err
        saved = TrainConfig(**state["config"])
        cfg = dataclasses.replace(saved, epochs=cfg.epochs, patience=cfg.patience)
    elif out.exists() and not overwrite:
        raise UsageError(f"{out}: already exists (pass --overwrite, or --resume to continue)")

    ds = Dataset.open(dataset)
    if len(ds) == 0:
        raise DatasetError(f"{dataset}: dataset has no frames")
    sp = ds.split(cfg.split)
    # model selection (early stopping, best checkpoint) uses the select rows; test rows are
    # never read here
    train_rows, val_rows = sp.train, sp.select
    if len(train_rows) == 0 or len(val_rows) == 0:
        raise DatasetError(f"{dataset}: split {cfg.split!r} has {len(train_rows)} train and "
                           f"{len(val_rows)} select frames; both must be non-empty (rebuild "
                           "the dataset for a three-way split, or change --split-pattern)")
    if state is not None and state.get("dataset_hash") != ds.manifest_hash:
        raise UsageError(f"{dataset}: not the dataset this run started on (manifest differs)")

    device = pick_device(cfg.device)
    log.info("training %s (%dx%d, yaw %s) on %s: %d training, %d validation frames (%s split), "
             "%s", cfg.architecture, cfg.input_width, cfg.input_height, cfg.yaw_encoding,
             dataset, len(train_rows), len(val_rows), cfg.split, device)
    if world > 1:
        import torch.distributed as dist
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)
    torch.manual_seed(cfg.seed)

    w, h = cfg.input_width, cfg.input_height
    frames = load_frames(ds, w, h, cache=cfg.cache)
    lab = ds.labels
    yaw_encoding = cfg.yaw_encoding
    targets = encode_labels(lab["x_m"], lab["y_m"], lab["yaw_deg"], yaw_encoding)
    outputs = targets.shape[1]

    from youbotloc.model.nets import resolve_params
    params = resolve_params(cfg.architecture, dict(cfg.arch_params))
    params["outputs"] = outputs
    module = build(cfg.architecture, params, (w, h), pretrained=state is None)
    mean, std = default_normalisation(cfg.architecture, params)
    if params.get("label_norm", True):
        off, scale = label_stats(targets[train_rows], outputs)
        module.set_label_stats(torch.from_numpy(off), torch.from_numpy(scale))
    module.to(device)
    if world > 1 and device.type == "cuda":
        module = torch.nn.SyncBatchNorm.convert_sync_batchnorm(module)
    net: Any = module
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        net = DDP(module, device_ids=[device.index] if device.type == "cuda" else None)

    opt = torch.optim.Adam(module.parameters(), lr=cfg.learning_rate,
                           weight_decay=cfg.weight_decay)
    use_amp = cfg.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    lw = torch.from_numpy(loss_weights(outputs)).to(device)

    meta = ModelMeta(
        architecture=cfg.architecture, arch_params={k: v for k, v in params.items()
                                                    if k != "outputs"},
        input_width=w, input_height=h, mean=mean, std=std, yaw_encoding=yaw_encoding,
        dataset_hash=ds.manifest_hash, camera=ds.camera,
        arm_viewing_pose=(tuple(float(v) for v in ds.manifest["arm_viewing_pose"])
                          if ds.manifest.get("arm_viewing_pose") is not None else None),
        label_frame=str(ds.manifest.get("label_frame") or "camera"),
        camera_in_base=(tuple(float(v) for v in np.asarray(ds.manifest["camera_in_base"],
                                                           dtype=float).ravel())
                        if ds.manifest.get("camera_in_base") is not None else None),
        train={"config": dataclasses.asdict(cfg), "dataset": str(dataset),
               "train_frames": int(len(train_rows)), "val_frames": int(len(val_rows))})

    history: list[dict[str, float]] = []
    start_epoch, best_val, best_epoch, bad = 1, math.inf, 0, 0
    if state is not None:
        module.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if use_amp and state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        start_epoch = int(state["epoch"]) + 1
        best_val, best_epoch, bad = float(state["best_val"]), int(state["best_epoch"]), \
            int(state["bad_epochs"])
        history = [dict(hh) for hh in state["history"]]
        _set_rng_state(state["rng"])
        log.info("resuming from epoch %d (best %.3f at epoch %d)", start_epoch - 1, best_val,
                 best_epoch)

    fs = FrameSet(frames, targets, train_rows)
    loader_kw: dict[str, Any] = {"batch_size": cfg.batch_size, "num_workers": cfg.workers,
                                 "pin_memory": device.type == "cuda", "drop_last": False}
    sampler: Any = None
    if world > 1:
        from torch.utils.data.distributed import DistributedSampler
        sampler = DistributedSampler(cast(Any, fs), num_replicas=world, rank=rank, shuffle=True,
                                     seed=cfg.seed)
    bar = _Progress(progress and rank == 0)
    stopped_early = False
    val_batch = max(cfg.batch_size, 64)
    val_targets = targets[val_rows]
    n_before = len(history)
    epochs = range(start_epoch, cfg.epochs + 1) if bad < cfg.patience else range(0)
    for epoch in epochs:
        t0 = time.monotonic()
        if sampler is not None:
            sampler.set_epoch(epoch)
            order: Any = sampler
        else:  # a permutation that depends only on (seed, epoch): resume repeats it exactly
            order = np.random.default_rng([cfg.seed, epoch]).permutation(len(fs)).tolist()
        loader: Any = torch.utils.data.DataLoader(cast(Any, fs), sampler=order, **loader_kw)
        aug = (Augment(cfg.brightness, cfg.contrast, cfg.shift, cfg.zoom,
                       seed=cfg.seed * 100_003 + epoch) if cfg.augment else None)
        net.train()
        tot, n_seen = 0.0, 0
        for bi, (xb, yb) in enumerate(loader):
            xb = xb.to(device, non_blocking=True)
            yb = yb.to(device, non_blocking=True)
            with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
                pred = net(to_input(xb, mean, std, aug))
            loss = pose_loss(pred.float(), yb, lw)
            if not torch.isfinite(loss):
                raise ModelError(f"training diverged at epoch {epoch} (loss {loss.item()}); "
                                 "lower train.learning_rate")
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            tot += float(loss.item()) * len(xb)
            n_seen += len(xb)
            if bi % 5 == 0:
                bar.update(epoch, cfg.epochs, n_seen, len(fs) // world, tot / n_seen)
        bar.close()
        train_s = time.monotonic() - t0
        module.eval()
        pred = _run_batches(module, frames, targets, val_rows, mean, std, device, val_batch)
        val_loss = float((np.abs(pred - val_targets) * loss_weights(outputs)).sum(1).mean() / 3)
        pos_e, yaw_e = _val_errors(pred, val_targets, meta)
        improved = not math.isfinite(best_val) or val_loss < best_val - MIN_DELTA * abs(best_val)
        if improved:
            best_val, best_epoch, bad = val_loss, epoch, 0
        else:
            bad += 1
        row = {"epoch": epoch, "train_loss": tot / max(n_seen, 1), "val_loss": val_loss,
               "val_pos_err_m": pos_e, "val_yaw_err_deg": yaw_e,
               "lr": opt.param_groups[0]["lr"], "seconds": time.monotonic() - t0,
               "images_per_s": n_seen / max(train_s, 1e-9), "best": int(improved)}
        history.append(row)
        log.info("epoch %d/%d: train %.3f  val %.3f  val error %.3f m %.2f deg  %.0f img/s%s",
                 epoch, cfg.epochs, row["train_loss"], val_loss, pos_e, yaw_e,
                 row["images_per_s"], "  *best" if improved else "")
        if on_epoch is not None:
            on_epoch(row)
        if rank == 0:
            if improved:
                save_model(out, module, dataclasses.replace(meta, train={
                    **meta.train, "best_epoch": best_epoch, "best_val_loss": best_val,
                    "val_pos_err_m": pos_e, "val_yaw_err_deg": yaw_e}))
            last = {"model": module.state_dict(), "optimizer": opt.state_dict(),
                    "scaler": scaler.state_dict() if use_amp else {}, "epoch": epoch,
                    "best_val": best_val, "best_epoch": best_epoch, "bad_epochs": bad,
                    "history": history, "rng": _rng_state(), "config": dataclasses.asdict(cfg),
                    "dataset_hash": ds.manifest_hash}
            tmp = paths["last"].with_name(paths["last"].name + ".tmp")
            torch.save(last, tmp)
            os.replace(tmp, paths["last"])
            _write_log(history, paths["log"])
        if bad >= cfg.patience:
            stopped_early = epoch < cfg.epochs
            break
    if rank == 0 and history:
        _plot_curves(history, paths["curves"])
    seconds = time.monotonic() - t_start
    best = next(hh for hh in history if hh["epoch"] == best_epoch) if best_epoch else history[-1]
    if rank == 0 and hasattr(module, "set_bank"):
        _fill_bank(out, frames, targets, train_rows, device)
    if world > 1:
        import torch.distributed as dist
        dist.barrier()
    return TrainResult(out, best_epoch, best_val, float(best["val_pos_err_m"]),
                       float(best["val_yaw_err_deg"]), len(history) - n_before, stopped_early,
                       seconds, history)


def _fill_bank(out: Path, frames: np.ndarray, targets: np.ndarray, rows: np.ndarray,
               device: Any) -> None:
    """Hybrid models: store the best checkpoint's training embeddings and poses in it."""
    import torch

    from youbotloc.model.io import load_model
    loaded = load_model(out, map_location=device)
    m: Any = loaded.module
    meta = loaded.meta
    if getattr(m, "bank_size", 0):
        return
    keys = []
    with torch.no_grad():
        for s in range(0, len(rows), 64):
            x = torch.from_numpy(np.ascontiguousarray(frames[rows[s:s + 64]])).to(device)
            keys.append(m.key(to_input(x, meta.mean, meta.std)).float().cpu())
    m.set_bank(torch.cat(keys), torch.from_numpy(targets[rows]))
    params = {**meta.arch_params, **m.arch_params_update()}
    save_model(out, m, dataclasses.replace(meta, arch_params=params))
    log.info("hybrid: stored %d training embeddings in %s", len(rows), out)
