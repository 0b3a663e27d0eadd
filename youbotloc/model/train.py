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

import dataclasses
import functools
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
from youbotloc.dataset.format import Dataset, Split
from youbotloc.dataset.plot import can_plot
from youbotloc.errors import DatasetError, ModelError, UsageError
from youbotloc.model.batches import (
    backbone_features,
    check_batches,
    epoch_batches,
    predict,
    run_batches,
)
from youbotloc.model.checkpoints import (
    check_output,
    load_state,
    rng_state,
    save_or_rescue,
    save_state,
    set_rng_state,
    side_paths,
)
from youbotloc.model.curves import CURVES_NEED, plot_curves, write_log
from youbotloc.model.data import Augment, FrameSet, load_frames, to_input
from youbotloc.model.hybrid import finish_hybrid
from youbotloc.model.io import ModelMeta, same_aspect, save_model
from youbotloc.model.loss import label_stats, loss_weights, pose_loss, select_errors
from youbotloc.model.preprocess import encode_labels

log = logging.getLogger(__name__)

#: relative decrease of the validation loss that counts as an improvement (early stopping)
MIN_DELTA = 1e-4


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


def aspect_text(w: int, h: int) -> str:
    """``640x480 (4:3)``."""
    g = math.gcd(int(w), int(h)) or 1
    return f"{w}x{h} ({w // g}:{h // g})"


def fit_input_size(cfg: TrainConfig, image_size: tuple[int, int], *, auto: bool) -> TrainConfig:
    """Match the network input's aspect to the dataset's images.

    ``auto`` (no input size was asked for): the default width at the dataset's aspect, said in
    the log. Otherwise a different aspect is refused: ``evaluate`` and ``run`` would refuse the
    model anyway.

    Raises:
        UsageError: an asked-for input size whose aspect differs from the images'.
    """
    dw, dh = image_size
    w, h = cfg.input_width, cfg.input_height
    if not dw or not dh or same_aspect(dw, dh, w, h):
        return cfg
    if auto:
        nh = max(16, int(round(w * dh / dw / 2)) * 2)
        log.warning("dataset images are %s, the default input %s is not: training at %dx%d "
                    "(the default width at the dataset's aspect; --input-size sets another)",
                    aspect_text(dw, dh), aspect_text(w, h), w, nh)
        return dataclasses.replace(cfg, input_height=nh)
    raise UsageError(f"input size {aspect_text(w, h)} does not match the dataset's images "
                     f"{aspect_text(dw, dh)}; evaluate and run would refuse the model. Pass "
                     f"--input-size {w}x{max(16, int(round(w * dh / dw)))} (or leave it out)")


@dataclass
class TrainData:
    """The dataset as training reads it: the split's train rows fit the network, its select
    rows pick the best epoch; ``targets`` are the encoded labels of every row."""

    ds: Dataset
    split: Split
    train_rows: np.ndarray
    val_rows: np.ndarray
    targets: np.ndarray

    @property
    def outputs(self) -> int:
        return int(self.targets.shape[1])


@dataclass
class Network:
    """The network being trained: ``module`` (with the hybrid's bank), ``base_net`` (the pose
    network inside a hybrid, else the module), ``net`` (what the loop calls: the module, or its
    DistributedDataParallel wrapper), the architecture's resolved ``params``, and with a frozen
    backbone its features of the fit rows, computed once."""

    module: Any
    base_net: Any
    params: dict[str, Any]
    frozen: bool
    net: Any = None
    mean: Any = None
    std: Any = None
    feats: np.ndarray | None = None


@dataclass
class Optimiser:
    """Adam on the trainable parameters, the mixed-precision scaler and the loss weights."""

    opt: Any
    scaler: Any
    use_amp: bool
    weights: Any


@dataclass
class Progress:
    """Where a run stands: the next epoch, the best select loss so far and its epoch, the
    epochs since it improved, and one log row per epoch."""

    start_epoch: int = 1
    best_val: float = math.inf
    best_epoch: int = 0
    bad: int = 0
    history: list[dict[str, float]] = field(default_factory=list)


def _resume_or_refuse(out: Path, paths: dict[str, Path], cfg: TrainConfig, *, resume: bool,
                      overwrite: bool) -> tuple[dict[str, Any] | None, TrainConfig]:
    """The resume state and its config (``epochs`` and ``patience`` from ``cfg``), or none;
    an existing model file without ``overwrite`` or ``resume`` is refused."""
    if resume:
        state = load_state(paths["last"])
        saved = TrainConfig(**state["config"])
        return state, dataclasses.replace(saved, epochs=cfg.epochs, patience=cfg.patience)
    if out.exists() and not overwrite:
        raise UsageError(f"{out}: already exists (pass --overwrite, or --resume to continue)")
    return None, cfg


def _open_data(dataset: str | Path, cfg: TrainConfig, state: dict[str, Any] | None, *,
               auto_input_size: bool) -> tuple[TrainData, TrainConfig]:
    """The dataset, its split and its encoded labels, checked; the config with the input size
    fitted to the images (a new run)."""
    ds = Dataset.open(dataset)
    if len(ds) == 0:
        raise DatasetError(f"{dataset}: dataset has no frames")
    sp = ds.split(cfg.split)
    # model selection (early stopping, best checkpoint, the hybrid's settings) uses the
    # select rows; test rows are never read here
    train_rows, val_rows = sp.train, sp.select
    if len(train_rows) == 0 or len(val_rows) == 0:
        raise DatasetError(f"{dataset}: split {cfg.split!r} has {len(train_rows)} train and "
                           f"{len(val_rows)} select frames; both must be non-empty (rebuild "
                           "the dataset for a three-way split, or change --split-pattern)")
    if state is not None and state.get("dataset_hash") != ds.manifest_hash:
        raise UsageError(f"{dataset}: not the dataset this run started on (manifest differs)")
    if state is None:
        cfg = fit_input_size(cfg, ds.image_size, auto=auto_input_size)
    lab = ds.labels
    targets = encode_labels(lab["x_m"], lab["y_m"], lab["yaw_deg"], cfg.yaw_encoding)
    bad_rows = np.flatnonzero(~np.isfinite(targets).all(axis=1))
    if bad_rows.size:
        raise DatasetError(f"{dataset}: {bad_rows.size} label row(s) are not finite (first: row "
                           f"{int(bad_rows[0])}); rebuild the dataset")
    return TrainData(ds, sp, train_rows, val_rows, targets), cfg


def _build_network(cfg: TrainConfig, data: TrainData, *, pretrained: bool, world: int,
                   rank: int, out: Path) -> Network:
    """The network, built and its sizes checked before any frame is decoded; refuses a frozen
    backbone that is not pretrained or under torchrun, a batch of one with batch normalisation,
    and (rank 0) a model folder without room for the files."""
    import torch

    from youbotloc.model.nets import build, resolve_params
    params = resolve_params(cfg.architecture, dict(cfg.arch_params))
    params["outputs"] = data.outputs
    torch.manual_seed(cfg.seed)
    module = build(cfg.architecture, params, (cfg.input_width, cfg.input_height),
                   pretrained=pretrained)
    base_net: Any = getattr(module, "base", module)
    frozen = cfg.freeze_backbone
    if frozen and not getattr(base_net, "pretrained_backbone", False):
        raise UsageError(f"train.freeze_backbone needs a pretrained backbone "
                         f"(efficientnet_lite0, or hybrid with base efficientnet_lite0); "
                         f"{cfg.architecture!r} has none")
    if frozen and world > 1:
        raise UsageError("train.freeze_backbone runs in one process (the head trains in "
                         "minutes); start it without torchrun")
    fixed = ({id(y) for b in base_net.backbone_modules() for y in b.modules()} if frozen
             else set())
    has_bn = any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and id(m) not in fixed
                 for m in module.modules())
    check_batches(len(data.train_rows), cfg.batch_size, world, has_bn)
    n_param_bytes = sum(p.numel() * p.element_size() for p in module.parameters())
    n_param_bytes += sum(b.numel() * b.element_size() for b in module.buffers())
    if rank == 0:
        # model + resume state (weights, two Adam moments) + the hybrid's bank, with margin
        bank = len(data.train_rows) * 4 * (data.outputs + int(params.get("embed_dim") or 256))
        check_output(out, 4 * n_param_bytes + bank + 16 * 2**20)
    return Network(module, base_net, params, frozen)


def _start_processes(world: int, device: Any) -> None:
    """Under torchrun: join the process group (NCCL on CUDA, else gloo)."""
    if world <= 1:
        return
    import torch
    import torch.distributed as dist
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        torch.cuda.set_device(device)


def _place(nw: Network, cfg: TrainConfig, data: TrainData, frames: np.ndarray, device: Any,
           world: int) -> None:
    """Normalisation and label statistics into the network, onto ``device`` (synchronised
    batch norm and DistributedDataParallel under torchrun), and a frozen backbone's features
    of the fit rows."""
    import torch

    from youbotloc.model.nets import default_normalisation
    nw.mean, nw.std = default_normalisation(cfg.architecture, nw.params)
    if nw.params.get("label_norm", True):
        off, scale = label_stats(data.targets[data.train_rows], data.outputs)
        nw.module.set_label_stats(torch.from_numpy(off), torch.from_numpy(scale))
    nw.module.to(device)
    if world > 1 and device.type == "cuda":
        nw.module = torch.nn.SyncBatchNorm.convert_sync_batchnorm(nw.module)
        nw.base_net = getattr(nw.module, "base", nw.module)
    nw.net = nw.module
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        nw.net = DDP(nw.module, device_ids=[device.index] if device.type == "cuda" else None)
    if nw.frozen:
        for m in nw.base_net.backbone_modules():
            m.requires_grad_(False)
        if cfg.augment:
            log.warning("augment does not apply with freeze_backbone (the backbone's features "
                        "are computed once); training the head without it")
        nw.feats = backbone_features(nw.base_net, frames, data.split.fit_rows, nw.mean, nw.std,
                                     device, max(cfg.batch_size, 32))


def _optimiser(nw: Network, cfg: TrainConfig, device: Any, outputs: int) -> Optimiser:
    import torch
    trainable = [p for p in nw.module.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    use_amp = cfg.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    weights = torch.from_numpy(loss_weights(outputs)).to(device)
    return Optimiser(opt, scaler, use_amp, weights)


def _model_meta(cfg: TrainConfig, nw: Network, data: TrainData, dataset: str | Path
                ) -> ModelMeta:
    """What the model file says of itself: architecture, input, normalisation, the dataset,
    camera and split it was trained on."""
    ds, sp = data.ds, data.split
    split_info = {"kind": cfg.split, "params": ds.split_params(cfg.split),
                  "rows": {"train": int(len(data.train_rows)), "select": int(len(data.val_rows)),
                           "test": int(len(sp.test))}}
    return ModelMeta(
        architecture=cfg.architecture, arch_params={k: v for k, v in nw.params.items()
                                                    if k != "outputs"},
        input_width=cfg.input_width, input_height=cfg.input_height, mean=nw.mean, std=nw.std,
        yaw_encoding=cfg.yaw_encoding, dataset_hash=ds.manifest_hash, camera=ds.camera,
        arm_viewing_pose=(tuple(float(v) for v in ds.manifest["arm_viewing_pose"])
                          if ds.manifest.get("arm_viewing_pose") is not None else None),
        label_frame=str(ds.manifest.get("label_frame") or "camera"),
        camera_in_base=(tuple(float(v) for v in np.asarray(ds.manifest["camera_in_base"],
                                                           dtype=float).ravel())
                        if ds.manifest.get("camera_in_base") is not None else None),
        train={"config": dataclasses.asdict(cfg), "dataset": str(dataset),
               "split": split_info, "train_frames": int(len(data.train_rows)),
               "select_frames": int(len(data.val_rows)), "val_frames": int(len(data.val_rows))})


def _restore(state: dict[str, Any] | None, nw: Network, optim: Optimiser) -> Progress:
    """A new run's progress, or the resumed run's: weights, optimiser, scaler, RNG states."""
    if state is None:
        return Progress()
    nw.module.load_state_dict(state["model"])
    optim.opt.load_state_dict(state["optimizer"])
    if optim.use_amp and state.get("scaler"):
        optim.scaler.load_state_dict(state["scaler"])
    pr = Progress(int(state["epoch"]) + 1, float(state["best_val"]), int(state["best_epoch"]),
                  int(state["bad_epochs"]), [dict(hh) for hh in state["history"]])
    set_rng_state(state["rng"])
    log.info("resuming from epoch %d (best %.3f at epoch %d)", pr.start_epoch - 1, pr.best_val,
             pr.best_epoch)
    return pr


def _train_epoch(nw: Network, optim: Optimiser, cfg: TrainConfig, fs: FrameSet, sampler: Any,
                 loader_kw: dict[str, Any], epoch: int, device: Any, bar: _Progress,
                 world: int) -> tuple[float, int]:
    """One pass over the train rows in an order that depends only on (seed, epoch), so a
    resumed run repeats it; (summed loss, frames seen)."""
    import torch
    if sampler is not None:
        sampler.set_epoch(epoch)
        order: list[int] = list(sampler)
    else:  # a permutation that depends only on (seed, epoch): resume repeats it exactly
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(fs)).tolist()
    loader: Any = torch.utils.data.DataLoader(
        cast(Any, fs), batch_sampler=epoch_batches(order, cfg.batch_size), **loader_kw)
    aug = (Augment(cfg.brightness, cfg.contrast, cfg.shift, cfg.zoom,
                   seed=cfg.seed * 100_003 + epoch) if cfg.augment and not nw.frozen else None)
    nw.net.train()
    if nw.frozen:
        for m in nw.base_net.backbone_modules():
            m.eval()
    tot, n_seen = 0.0, 0
    for bi, (xb, yb) in enumerate(loader):
        xb = xb.to(device, non_blocking=True)
        yb = yb.to(device, non_blocking=True)
        with torch.autocast(device.type, dtype=torch.float16, enabled=optim.use_amp):
            if nw.frozen:
                pred = nw.base_net.last(nw.base_net.head(xb))
            else:
                pred = nw.net(to_input(xb, nw.mean, nw.std, aug))
        loss = pose_loss(pred.float(), yb, optim.weights)
        if not torch.isfinite(loss):
            raise ModelError(f"the training loss is {loss.item()} at epoch {epoch}, batch "
                             f"{bi + 1}: the labels are finite, so the optimiser diverged; "
                             f"lower train.learning_rate (now {cfg.learning_rate:g})")
        optim.opt.zero_grad(set_to_none=True)
        optim.scaler.scale(loss).backward()
        optim.scaler.step(optim.opt)
        optim.scaler.update()
        tot += float(loss.item()) * len(xb)
        n_seen += len(xb)
        if bi % 5 == 0:
            bar.update(epoch, cfg.epochs, n_seen, len(fs) // world, tot / n_seen)
    bar.close()
    return tot, n_seen


def _predict_select(nw: Network, data: TrainData, frames: np.ndarray, device: Any,
                    batch: int) -> np.ndarray:
    """The network's outputs on the select rows (eval mode, no gradients)."""
    nw.module.eval()
    if nw.feats is not None:
        base = nw.base_net
        return predict(lambda f: base.last(base.head(f)), nw.feats, data.val_rows, device,
                       batch, data.outputs)
    return run_batches(nw.module, frames, data.targets, data.val_rows, nw.mean, nw.std, device,
                       batch)


def _save_epoch(nw: Network, optim: Optimiser, pr: Progress, cfg: TrainConfig, meta: ModelMeta,
                data: TrainData, paths: dict[str, Path], out: Path, epoch: int,
                improved: bool, row: dict[str, float]) -> None:
    """Rank 0 after an epoch: the model file when the select loss improved, the resume state
    and the log."""
    if improved:
        best_meta = dataclasses.replace(meta, train={
            **meta.train, "best_epoch": pr.best_epoch, "best_val_loss": pr.best_val,
            "val_pos_err_m": row["val_pos_err_m"], "val_yaw_err_deg": row["val_yaw_err_deg"]})
        save_or_rescue(functools.partial(save_model, module=nw.module, meta=best_meta), out)
    last = {"model": nw.module.state_dict(), "optimizer": optim.opt.state_dict(),
            "scaler": optim.scaler.state_dict() if optim.use_amp else {}, "epoch": epoch,
            "best_val": pr.best_val, "best_epoch": pr.best_epoch, "bad_epochs": pr.bad,
            "history": pr.history, "rng": rng_state(), "config": dataclasses.asdict(cfg),
            "dataset_hash": data.ds.manifest_hash}
    save_or_rescue(functools.partial(save_state, last), paths["last"])
    write_log(pr.history, paths["log"])


def train(dataset: str | Path, out: str | Path, cfg: TrainConfig, *, resume: bool = False,
          overwrite: bool = False, progress: bool = True,
          on_epoch: Callable[[dict[str, float]], None] | None = None,
          auto_input_size: bool = False, curves: bool | None = None) -> TrainResult:
    """Train a pose network on ``dataset`` and write the best model to ``out``.

    The split's ``train`` rows fit the network; its ``select`` rows pick the best epoch (early
    stopping) and, for a hybrid, ``k``, ``mode`` and ``blend``; its ``test`` rows are never
    read. The reported errors are those of the saved model on the select rows.

    Args:
        cfg: the ``train:`` section (architecture, input size, optimiser, split, ...).
        resume: continue from ``OUT.last.pt`` (same config; ``epochs`` and ``patience`` may grow).
        overwrite: replace an existing ``out`` instead of refusing.
        on_epoch: called with each epoch's log row (tests, notebooks).
        auto_input_size: no input size was asked for: use the dataset's aspect if the
            configured one differs (else a different aspect is refused).
        curves: write ``OUT.curves.png`` (none: when matplotlib is installed, else a one-line
            warning says they are skipped).

    Raises:
        DatasetError: the dataset or its split is unusable.
        ModelError / UsageError: bad architecture, existing or unwritable output, nothing to
            resume, a batch of one with batch normalisation, a loss that is not finite.
    """
    if curves is None:  # before any work: the curves are written at the end
        curves = can_plot(CURVES_NEED)
    t_start = time.monotonic()
    out = Path(out)
    paths = side_paths(out)
    if not curves:
        del paths["curves"]  # no matplotlib: no curves file (warned above)
    world, rank = _ddp_info()
    state, cfg = _resume_or_refuse(out, paths, cfg, resume=resume, overwrite=overwrite)
    data, cfg = _open_data(dataset, cfg, state, auto_input_size=auto_input_size)
    device = pick_device(cfg.device)
    nw = _build_network(cfg, data, pretrained=state is None, world=world, rank=rank, out=out)
    log.info("training %s (%dx%d, yaw %s%s) on %s: %d train, %d select frames (%s split; "
             "%d test frames not read), %s", cfg.architecture, cfg.input_width,
             cfg.input_height, cfg.yaw_encoding, ", frozen backbone" if nw.frozen else "",
             dataset, len(data.train_rows), len(data.val_rows), cfg.split,
             len(data.split.test), device)
    _start_processes(world, device)
    frames = load_frames(data.ds, cfg.input_width, cfg.input_height, cache=cfg.cache)
    _place(nw, cfg, data, frames, device, world)
    optim = _optimiser(nw, cfg, device, data.outputs)
    meta = _model_meta(cfg, nw, data, dataset)
    pr = _restore(state, nw, optim)
    stopped_early, n_before = _epochs(nw, optim, pr, cfg, meta, data, frames, device, paths,
                                      out, world, rank, progress and rank == 0, on_epoch)
    return _finish(nw, pr, data, frames, device, paths, out, world, rank, t_start,
                   stopped_early, n_before)


def _epochs(nw: Network, optim: Optimiser, pr: Progress, cfg: TrainConfig, meta: ModelMeta,
            data: TrainData, frames: np.ndarray, device: Any, paths: dict[str, Path], out: Path,
            world: int, rank: int, progress: bool,
            on_epoch: Callable[[dict[str, float]], None] | None) -> tuple[bool, int]:
    """Epochs until ``cfg.epochs`` or ``patience`` epochs without improvement of the select
    loss; (stopped early, epochs in the history before this run)."""
    fs = FrameSet(nw.feats if nw.feats is not None else frames, data.targets, data.train_rows)
    loader_kw: dict[str, Any] = {"num_workers": cfg.workers,
                                 "pin_memory": device.type == "cuda"}
    sampler: Any = None
    if world > 1:
        from torch.utils.data.distributed import DistributedSampler
        sampler = DistributedSampler(cast(Any, fs), num_replicas=world, rank=rank, shuffle=True,
                                     seed=cfg.seed)
    bar = _Progress(progress)
    stopped_early = False
    val_batch = max(cfg.batch_size, 64)
    val_targets = data.targets[data.val_rows]
    lw = loss_weights(data.outputs)
    n_before = len(pr.history)
    epochs = range(pr.start_epoch, cfg.epochs + 1) if pr.bad < cfg.patience else range(0)
    for epoch in epochs:
        t0 = time.monotonic()
        tot, n_seen = _train_epoch(nw, optim, cfg, fs, sampler, loader_kw, epoch, device, bar,
                                   world)
        train_s = time.monotonic() - t0
        pred = _predict_select(nw, data, frames, device, val_batch)
        val_loss = float((np.abs(pred - val_targets) * lw).sum(1).mean() / 3)
        pos_e, yaw_e = select_errors(pred, val_targets, meta)
        if not math.isfinite(val_loss):
            raise ModelError(f"the select loss is not finite at epoch {epoch}: the optimiser "
                             f"diverged; lower train.learning_rate (now {cfg.learning_rate:g})")
        improved = not math.isfinite(pr.best_val) or \
            val_loss < pr.best_val - MIN_DELTA * abs(pr.best_val)
        if improved:
            pr.best_val, pr.best_epoch, pr.bad = val_loss, epoch, 0
        else:
            pr.bad += 1
        row = {"epoch": epoch, "train_loss": tot / max(n_seen, 1), "val_loss": val_loss,
               "val_pos_err_m": pos_e, "val_yaw_err_deg": yaw_e,
               "lr": optim.opt.param_groups[0]["lr"], "seconds": time.monotonic() - t0,
               "images_per_s": n_seen / max(train_s, 1e-9), "best": int(improved)}
        pr.history.append(row)
        log.info("epoch %d/%d: train %.3f  select %.3f  select error %.3f m %.2f deg  "
                 "%.0f img/s%s", epoch, cfg.epochs, row["train_loss"], val_loss, pos_e, yaw_e,
                 row["images_per_s"], "  *best" if improved else "")
        if on_epoch is not None:
            on_epoch(row)
        if rank == 0:
            _save_epoch(nw, optim, pr, cfg, meta, data, paths, out, epoch, improved, row)
        if pr.bad >= cfg.patience:
            stopped_early = epoch < cfg.epochs
            break
    return stopped_early, n_before


def _finish(nw: Network, pr: Progress, data: TrainData, frames: np.ndarray, device: Any,
            paths: dict[str, Path], out: Path, world: int, rank: int, t_start: float,
            stopped_early: bool, n_before: int) -> TrainResult:
    """The curves, a hybrid's bank and settings, and what the saved model scores on the select
    rows."""
    history = pr.history
    if rank == 0 and history and "curves" in paths:
        plot_curves(history, paths["curves"])
    best = next(hh for hh in history if hh["epoch"] == pr.best_epoch) if pr.best_epoch \
        else history[-1]
    sel_pos, sel_yaw, sel_loss = (float(best["val_pos_err_m"]), float(best["val_yaw_err_deg"]),
                                  float(pr.best_val))
    if rank == 0 and hasattr(nw.module, "set_bank"):
        sel_pos, sel_yaw, sel_loss = finish_hybrid(out, frames, data.targets, data.train_rows,
                                                   data.val_rows, device, nw.feats)
    if world > 1:
        import torch.distributed as dist
        dist.barrier()
    seconds = time.monotonic() - t_start
    return TrainResult(out, pr.best_epoch, sel_loss, sel_pos, sel_yaw, len(history) - n_before,
                       stopped_early, seconds, history)
