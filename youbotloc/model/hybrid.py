"""The end of a hybrid model's training: its bank of training keys and poses, and the retrieval
settings picked on the select rows."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.model.checkpoints import save_or_rescue
from youbotloc.model.data import to_input
from youbotloc.model.io import load_model, save_model
from youbotloc.model.loss import loss_weights, select_errors

log = logging.getLogger(__name__)


#: the hybrid's retrieval settings tried on the select rows: (mode, k) and blend
HYBRID_MODES = (("soft", 1), ("soft", 3), ("soft", 5), ("soft", 10), ("rerank", 5),
                ("rerank", 10), ("rerank", 20), ("rerank", 40))
HYBRID_BLENDS = (0.0, 0.25, 0.5, 0.75, 1.0)


def finish_hybrid(out: Path, frames: np.ndarray, targets: np.ndarray, train_rows: np.ndarray,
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
    pos, yaw = select_errors(pred, st, meta)
    rpos, ryaw = select_errors(sreg.cpu().numpy(), st, meta)
    params = {**meta.arch_params, **m.arch_params_update(), "mode": chosen[0], "k": chosen[1],
              "blend": chosen[2]}
    train_info = {**meta.train, "regression_pos_err_m": rpos, "regression_yaw_err_deg": ryaw,
                  "regression_val_loss": reg_loss, "val_pos_err_m": pos,
                  "val_yaw_err_deg": yaw, "best_val_loss": loss,
                  "answer": "hybrid retrieval blend (the saved model's output)",
                  "tuned_on": "select"}
    save_or_rescue(lambda p: save_model(p, m, dataclasses.replace(
        meta, arch_params=params, train=train_info)), out)
    log.info("saved model (hybrid, %s k=%d blend %.2f) on the select frames: %.3f m, %.2f deg "
             "(its regression head alone: %.3f m, %.2f deg)", chosen[0], chosen[1], chosen[2],
             pos, yaw, rpos, ryaw)
    return pos, yaw, loss
