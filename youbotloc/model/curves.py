"""The training log (``MODEL.log.csv``, one row per epoch) and the loss curves
(``MODEL.curves.png``)."""

from __future__ import annotations

import csv
from pathlib import Path

from youbotloc.dataset.plot import require_matplotlib
from youbotloc.files import atomic_path

LOG_COLUMNS = ("epoch", "train_loss", "val_loss", "val_pos_err_m", "val_yaw_err_deg", "lr",
               "seconds", "images_per_s", "best")


#: the loss curves, named in the warning when matplotlib is missing (they are skipped)
CURVES_NEED = "training's loss curves (curves.png)"


def plot_curves(history: list[dict[str, float]], path: Path) -> None:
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


def write_log(history: list[dict[str, float]], path: Path) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        w.writeheader()
        for h in history:
            w.writerow({k: h.get(k, "") for k in LOG_COLUMNS})
