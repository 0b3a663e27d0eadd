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
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.plot import require_matplotlib
from youbotloc.errors import DatasetError, ModelError, UsageError
from youbotloc.files import atomic_path, cache_dir
from youbotloc.files import check_output as check
from youbotloc.geometry import position_error_m, yaw_error_deg
from youbotloc.model.data import Augment, FrameSet, load_frames, to_input
from youbotloc.model.io import ModelMeta, load_model, save_model
from youbotloc.model.preprocess import ASPECT_TOLERANCE, decode_output, encode_labels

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
    return _predict(lambda x: module(to_input(x, mean, std)), frames, rows, device, batch,
                    targets.shape[1])


def _predict(fn: Callable[[Any], Any], data: np.ndarray, rows: np.ndarray, device: Any,
             batch: int, k: int) -> np.ndarray:
    """``fn`` on ``data[rows]`` in batches, no gradients: (len(rows), k) float32."""
    import torch
    outs = []
    with torch.no_grad():
        for s in range(0, len(rows), batch):
            x = torch.from_numpy(np.ascontiguousarray(data[rows[s:s + batch]])).to(device)
            outs.append(fn(x).float().cpu().numpy())
    return np.concatenate(outs) if outs else np.zeros((0, k), np.float32)


def epoch_batches(order: list[int], batch: int) -> list[list[int]]:
    """``order`` cut into batches of ``batch``; a last batch of one joins the one before it
    (batch normalisation cannot train on a single frame), so every frame is used."""
    out = [order[i:i + batch] for i in range(0, len(order), batch)]
    if len(out) > 1 and len(out[-1]) == 1:
        last = out.pop()
        out[-1] = out[-1] + last
    return out


def check_batches(n_train: int, batch: int, world: int, batch_norm: bool) -> None:
    """Refuse, before the first epoch, a run that would form a batch of one with batch
    normalisation (``ValueError: Expected more than 1 value per channel``).

    Raises:
        UsageError: too few training frames per process, or ``batch_size`` 1 with batch norm.
    """
    if not batch_norm:
        return
    per_rank = n_train // max(world, 1)
    if batch < 2:
        raise UsageError("train.batch_size 1 cannot train a network with batch normalisation "
                         "(cnn_bn, hybrid on cnn_bn): use --batch-size 2 or more")
    if per_rank < 2:
        raise UsageError(f"{n_train} training frame(s) for {world} process(es): batch "
                         "normalisation needs at least 2 per batch")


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
    if not dw or not dh or abs(w / h - dw / dh) <= ASPECT_TOLERANCE * (w / h):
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


def check_output(out: Path, need_bytes: int) -> None:
    """Before training: the model's folder exists or can be made, takes a file, and has room
    (:func:`youbotloc.files.check_output`).

    Raises:
        UsageError: the folder cannot be written or has less than ``need_bytes`` free.
    """
    check(out, what="the model", need_bytes=need_bytes)


def _save_or_rescue(write: Callable[[Path], Any], path: Path) -> None:
    """Write ``path`` with ``write`` (an atomic write: a failure leaves no temporary file);
    on a failure keep the checkpoint in the cache folder instead and stop with one line saying
    where it is."""
    try:
        write(path)
        return
    except OSError as err:
        reason = err.strerror or str(err)
    rescue = cache_dir() / "rescued" / path.name
    try:
        rescue.parent.mkdir(parents=True, exist_ok=True)
        write(rescue)
    except OSError as err2:
        raise ModelError(f"{path}: cannot write ({reason}), and not to {rescue} either "
                         f"({err2.strerror or err2})") from err2
    raise ModelError(f"{path}: cannot write ({reason}); the checkpoint was kept at {rescue}")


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


#: what the loss curves need, named in the error when matplotlib is missing
CURVES_NEED = "training's loss curves (curves.png)"


def _plot_curves(history: list[dict[str, float]], path: Path) -> None:
    require_matplotlib(CURVES_NEED)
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
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
    finally:
        plt.close(fig)


def _write_log(history: list[dict[str, float]], path: Path) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        w.writeheader()
        for h in history:
            w.writerow({k: h.get(k, "") for k in LOG_COLUMNS})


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
          on_epoch: Callable[[dict[str, float]], None] | None = None,
          auto_input_size: bool = False) -> TrainResult:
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

    Raises:
        DatasetError: the dataset or its split is unusable.
        ModelError / UsageError: bad architecture, existing or unwritable output, nothing to
            resume, a batch of one with batch normalisation, a loss that is not finite.
    """
    require_matplotlib(CURVES_NEED)  # before any work: the curves are written at the end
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
    outputs = targets.shape[1]

    device = pick_device(cfg.device)
    w, h = cfg.input_width, cfg.input_height
    from youbotloc.model.nets import resolve_params
    params = resolve_params(cfg.architecture, dict(cfg.arch_params))
    params["outputs"] = outputs
    # the network is built (and its sizes checked) before any frame is decoded
    torch.manual_seed(cfg.seed)
    module = build(cfg.architecture, params, (w, h), pretrained=state is None)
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
    check_batches(len(train_rows), cfg.batch_size, world, has_bn)
    n_param_bytes = sum(p.numel() * p.element_size() for p in module.parameters())
    n_param_bytes += sum(b.numel() * b.element_size() for b in module.buffers())
    if rank == 0:
        # model + resume state (weights, two Adam moments) + the hybrid's bank, with margin
        bank = len(train_rows) * 4 * (outputs + int(params.get("embed_dim") or 256))
        check_output(out, 4 * n_param_bytes + bank + 16 * 2**20)

    log.info("training %s (%dx%d, yaw %s%s) on %s: %d train, %d select frames (%s split; "
             "%d test frames not read), %s", cfg.architecture, w, h, cfg.yaw_encoding,
             ", frozen backbone" if frozen else "", dataset, len(train_rows), len(val_rows),
             cfg.split, len(sp.test), device)
    if world > 1:
        import torch.distributed as dist
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)

    frames = load_frames(ds, w, h, cache=cfg.cache)
    yaw_encoding = cfg.yaw_encoding
    mean, std = default_normalisation(cfg.architecture, params)
    if params.get("label_norm", True):
        off, scale = label_stats(targets[train_rows], outputs)
        module.set_label_stats(torch.from_numpy(off), torch.from_numpy(scale))
    module.to(device)
    if world > 1 and device.type == "cuda":
        module = torch.nn.SyncBatchNorm.convert_sync_batchnorm(module)
        base_net = getattr(module, "base", module)
    net: Any = module
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        net = DDP(module, device_ids=[device.index] if device.type == "cuda" else None)

    feats: np.ndarray | None = None
    if frozen:
        for m in base_net.backbone_modules():
            m.requires_grad_(False)
        if cfg.augment:
            log.warning("augment does not apply with freeze_backbone (the backbone's features "
                        "are computed once); training the head without it")
        feats = backbone_features(base_net, frames, sp.fit_rows, mean, std, device,
                                  max(cfg.batch_size, 32))
    trainable = [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    use_amp = cfg.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    lw = torch.from_numpy(loss_weights(outputs)).to(device)

    def forward(xb: Any, aug: Augment | None) -> Any:
        if frozen:
            return base_net.last(base_net.head(xb))
        return net(to_input(xb, mean, std, aug))

    def predict(rows: np.ndarray) -> np.ndarray:
        module.eval()
        if feats is not None:
            return _predict(lambda f: base_net.last(base_net.head(f)), feats, rows, device,
                            val_batch, outputs)
        return _run_batches(module, frames, targets, rows, mean, std, device, val_batch)

    split_info = {"kind": cfg.split, "params": ds.split_params(cfg.split),
                  "rows": {"train": int(len(train_rows)), "select": int(len(val_rows)),
                           "test": int(len(sp.test))}}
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
               "split": split_info, "train_frames": int(len(train_rows)),
               "select_frames": int(len(val_rows)), "val_frames": int(len(val_rows))})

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

    fs = FrameSet(feats if feats is not None else frames, targets, train_rows)
    loader_kw: dict[str, Any] = {"num_workers": cfg.workers,
                                 "pin_memory": device.type == "cuda"}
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
            order: list[int] = list(sampler)
        else:  # a permutation that depends only on (seed, epoch): resume repeats it exactly
            order = np.random.default_rng([cfg.seed, epoch]).permutation(len(fs)).tolist()
        loader: Any = torch.utils.data.DataLoader(
            cast(Any, fs), batch_sampler=epoch_batches(order, cfg.batch_size), **loader_kw)
        aug = (Augment(cfg.brightness, cfg.contrast, cfg.shift, cfg.zoom,
                       seed=cfg.seed * 100_003 + epoch) if cfg.augment and not frozen else None)
        net.train()
        if frozen:
            for m in base_net.backbone_modules():
                m.eval()
        tot, n_seen = 0.0, 0
        for bi, (xb, yb) in enumerate(loader):
            xb = xb.to(device, non_blocking=True)
            yb = yb.to(device, non_blocking=True)
            with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
                pred = forward(xb, aug)
            loss = pose_loss(pred.float(), yb, lw)
            if not torch.isfinite(loss):
                raise ModelError(f"the training loss is {loss.item()} at epoch {epoch}, batch "
                                 f"{bi + 1}: the labels are finite, so the optimiser diverged; "
                                 f"lower train.learning_rate (now {cfg.learning_rate:g})")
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
        pred = predict(val_rows)
        val_loss = float((np.abs(pred - val_targets) * loss_weights(outputs)).sum(1).mean() / 3)
        pos_e, yaw_e = _val_errors(pred, val_targets, meta)
        if not math.isfinite(val_loss):
            raise ModelError(f"the select loss is not finite at epoch {epoch}: the optimiser "
                             f"diverged; lower train.learning_rate (now {cfg.learning_rate:g})")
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
        log.info("epoch %d/%d: train %.3f  select %.3f  select error %.3f m %.2f deg  "
                 "%.0f img/s%s", epoch, cfg.epochs, row["train_loss"], val_loss, pos_e, yaw_e,
                 row["images_per_s"], "  *best" if improved else "")
        if on_epoch is not None:
            on_epoch(row)
        if rank == 0:
            if improved:
                best_meta = dataclasses.replace(meta, train={
                    **meta.train, "best_epoch": best_epoch, "best_val_loss": best_val,
                    "val_pos_err_m": pos_e, "val_yaw_err_deg": yaw_e})
                _save_or_rescue(functools.partial(save_model, module=module, meta=best_meta),
                                out)
            last = {"model": module.state_dict(), "optimizer": opt.state_dict(),
                    "scaler": scaler.state_dict() if use_amp else {}, "epoch": epoch,
                    "best_val": best_val, "best_epoch": best_epoch, "bad_epochs": bad,
                    "history": history, "rng": _rng_state(), "config": dataclasses.asdict(cfg),
                    "dataset_hash": ds.manifest_hash}
            _save_or_rescue(functools.partial(_save_state, last), paths["last"])
            _write_log(history, paths["log"])
        if bad >= cfg.patience:
            stopped_early = epoch < cfg.epochs
            break
    if rank == 0 and history:
        _plot_curves(history, paths["curves"])
    best = next(hh for hh in history if hh["epoch"] == best_epoch) if best_epoch else history[-1]
    sel_pos, sel_yaw, sel_loss = (float(best["val_pos_err_m"]), float(best["val_yaw_err_deg"]),
                                  float(best_val))
    if rank == 0 and hasattr(module, "set_bank"):
        sel_pos, sel_yaw, sel_loss = _finish_hybrid(out, frames, targets, train_rows, val_rows,
                                                    device, feats)
    if world > 1:
        import torch.distributed as dist
        dist.barrier()
    seconds = time.monotonic() - t_start
    return TrainResult(out, best_epoch, sel_loss, sel_pos, sel_yaw, len(history) - n_before,
                       stopped_early, seconds, history)


def _save_state(state: dict[str, Any], path: Path) -> None:
    import torch
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def backbone_features(net: Any, frames: np.ndarray, rows: np.ndarray, mean: Any, std: Any,
                      device: Any, batch: int = 32) -> np.ndarray:
    """The frozen backbone's features of ``frames[rows]``, computed once: (N, D) float32 with
    zeros in rows not asked for."""
    t0 = time.monotonic()
    for m in net.backbone_modules():
        m.eval()
    got = _predict(lambda x: net.features(to_input(x, mean, std)).flatten(1), frames, rows,
                   device, batch, 0)
    out = np.zeros((len(frames), got.shape[1]), np.float32)
    out[rows] = got
    dt = time.monotonic() - t0
    log.info("frozen backbone: features of %d frames computed once in %.0f s (%.0f images/s)",
             len(rows), dt, len(rows) / max(dt, 1e-9))
    return out


#: the hybrid's retrieval settings tried on the select rows: (mode, k) and blend
HYBRID_MODES = (("soft", 1), ("soft", 3), ("soft", 5), ("soft", 10), ("rerank", 5),
                ("rerank", 10), ("rerank", 20), ("rerank", 40))
HYBRID_BLENDS = (0.0, 0.25, 0.5, 0.75, 1.0)


def _finish_hybrid(out: Path, frames: np.ndarray, targets: np.ndarray, train_rows: np.ndarray,
                   select_rows: np.ndarray, device: Any, feats: np.ndarray | None
                   ) -> tuple[float, float, float]:
    """Hybrid models: store the best checkpoint's training keys and poses in it, pick ``mode``,
    ``k`` and ``blend`` on the select rows (``tune: true``; never on test rows), save, and
    return the saved model's (position m, yaw deg, loss) on the select rows: what it answers."""
    import torch

    loaded = load_model(out, map_location=device)
    m: Any = loaded.module
    meta = loaded.meta
    m.eval()

    def keys_and_reg(rows: np.ndarray) -> tuple[Any, Any]:
        ks, rs = [], []
        with torch.no_grad():
            for s in range(0, len(rows), 64):
                r = rows[s:s + 64]
                x = torch.from_numpy(np.ascontiguousarray(frames[r])).to(device)
                xin = to_input(x, meta.mean, meta.std)
                if feats is not None:
                    f = m.base.head(torch.from_numpy(feats[r]).to(device))
                else:
                    f = m.base.embed(xin)
                ks.append(m.key(xin, f).float())
                rs.append(m.base.last(f).float())
        return torch.cat(ks), torch.cat(rs)

    if not getattr(m, "bank_size", 0):
        keys, _ = keys_and_reg(train_rows)
        m.set_bank(keys, torch.from_numpy(targets[train_rows]).to(device))
        log.info("hybrid: stored %d training embeddings", len(train_rows))
    sk, sreg = keys_and_reg(select_rows)
    st = targets[select_rows]
    lw = loss_weights(targets.shape[1])

    def score() -> float:
        with torch.no_grad():
            pred = m.answer(sreg, sk).cpu().numpy()
        return float((np.abs(pred - st) * lw).sum(1).mean() / 3)

    reg_loss = float((np.abs(sreg.cpu().numpy() - st) * lw).sum(1).mean() / 3)
    chosen = (m.mode, m.k, m.blend)
    if bool(meta.arch_params.get("tune", True)):
        best = (score(), chosen)  # the configured settings win ties
        for mode, k in HYBRID_MODES:
            for blend in HYBRID_BLENDS:
                m.mode, m.k, m.blend = mode, k, blend
                sc = score()
                if sc < best[0] - 1e-9:
                    best = (sc, (mode, k, blend))
        chosen = best[1]
        m.mode, m.k, m.blend = chosen
        log.info("hybrid: picked mode %s, k %d, blend %.2f on the %d select frames (of %d "
                 "settings)", chosen[0], chosen[1], chosen[2], len(select_rows),
                 len(HYBRID_MODES) * len(HYBRID_BLENDS) + 1)
    with torch.no_grad():
        pred = m.answer(sreg, sk).cpu().numpy()
    loss = float((np.abs(pred - st) * lw).sum(1).mean() / 3)
    pos, yaw = _val_errors(pred, st, meta)
    rpos, ryaw = _val_errors(sreg.cpu().numpy(), st, meta)
    params = {**meta.arch_params, **m.arch_params_update(), "mode": chosen[0], "k": chosen[1],
              "blend": chosen[2]}
    train_info = {**meta.train, "regression_pos_err_m": rpos, "regression_yaw_err_deg": ryaw,
                  "regression_val_loss": reg_loss, "val_pos_err_m": pos,
                  "val_yaw_err_deg": yaw, "best_val_loss": loss,
                  "answer": "hybrid retrieval blend (the saved model's output)",
                  "tuned_on": "select"}
    _save_or_rescue(lambda p: save_model(p, m, dataclasses.replace(
        meta, arch_params=params, train=train_info)), out)
    log.info("saved model (hybrid, %s k=%d blend %.2f) on the select frames: %.3f m, %.2f deg "
             "(its regression head alone: %.3f m, %.2f deg)", chosen[0], chosen[1], chosen[2],
             pos, yaw, rpos, ryaw)
    return pos, yaw, loss
