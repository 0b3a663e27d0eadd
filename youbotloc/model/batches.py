"""Frames through a network in batches: the epoch's batches, the check that no batch is of one
frame under batch normalisation, and predictions, embeddings and backbone features without
gradients."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from youbotloc.errors import UsageError
from youbotloc.model.data import to_input

log = logging.getLogger(__name__)


def run_batches(module: Any, frames: np.ndarray, targets: np.ndarray, rows: np.ndarray,
                 mean: Any, std: Any, device: Any, batch: int) -> np.ndarray:
    """Outputs (len(rows), k) of ``module`` in eval mode."""
    return predict(lambda x: module(to_input(x, mean, std)), frames, rows, device, batch,
                    targets.shape[1])


def predict(fn: Callable[[Any], Any], data: np.ndarray, rows: np.ndarray, device: Any,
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


def backbone_features(net: Any, frames: np.ndarray, rows: np.ndarray, mean: Any, std: Any,
                      device: Any, batch: int = 32) -> np.ndarray:
    """The frozen backbone's features of ``frames[rows]``, computed once: (N, D) float32 with
    zeros in rows not asked for."""
    t0 = time.monotonic()
    for m in net.backbone_modules():
        m.eval()
    got = predict(lambda x: net.features(to_input(x, mean, std)).flatten(1), frames, rows,
                   device, batch, 0)
    out = np.zeros((len(frames), got.shape[1]), np.float32)
    out[rows] = got
    dt = time.monotonic() - t0
    log.info("frozen backbone: features of %d frames computed once in %.0f s (%.0f images/s)",
             len(rows), dt, len(rows) / max(dt, 1e-9))
    return out
