"""``youbotloc train DATASET --out MODEL``: fit the pose network (torch imported lazily)."""

from __future__ import annotations

import argparse
import logging

from youbotloc.cli.common import config_from_args, number
from youbotloc.config import Config
from youbotloc.config.flags import add_section_flags
from youbotloc.config.train import TrainConfig
from youbotloc.extras import require
from youbotloc.types import parse_size

log = logging.getLogger(__name__)

#: the key paths of the network input size
_SIZE_KEYS = (("train", "input_width"), ("train", "input_height"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train", help="train the pose network on a dataset",
        description="Train the pose CNN on DATASET and write the best checkpoint to MODEL "
                    "(plus MODEL.last.pt to resume, MODEL.log.csv and MODEL.curves.png). "
                    "Settings come from the config's train: section; options override them.")
    p.add_argument("dataset", help="dataset folder (youbotloc dataset build)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.pt)")
    p.add_argument("--input-size", metavar="WxH", help="network input size: sets "
                   "train.input_width and train.input_height (default: the configured size, "
                   "or the dataset's aspect when none is configured)")
    p.add_argument("--resume", action="store_true", help="continue from MODEL.last.pt")
    p.add_argument("--overwrite", action="store_true", help="replace an existing MODEL")
    p.add_argument("--threads", type=number(int, min=0, max=256), default=0,
                   help="CPU threads for torch (default: torch's choice)")
    add_section_flags(p, TrainConfig, ("train",),
                      renamed={"architecture": "arch", "learning_rate": "lr"})
    p.set_defaults(func=run)


def train_config(args: argparse.Namespace) -> Config:
    """The config with the command line applied: ``--input-size WxH`` sets both input fields
    (under the derived flags and ``--set``, which may still change one), then the derived
    flags (checked by the section's own rules)."""
    given = []
    if args.input_size:
        size = parse_size(args.input_size, what="--input-size", min_side=16)
        given = [(key, side, "--input-size") for key, side in zip(_SIZE_KEYS, size)]
    return config_from_args(args, given)


def input_size_given(cfg: Config) -> bool:
    """True when the config file, ``--set``, ``--input-size`` or ``--input-width/height``
    set the network input size (else the dataset's aspect may choose it)."""
    flagged = {path for path, _flag in cfg.flag_origins}
    return any(key in cfg.source.lines or key in flagged for key in _SIZE_KEYS)


def run(args: argparse.Namespace) -> int:
    cfg = train_config(args)
    require(["torch"], "train")  # before the dataset is read
    import torch

    from youbotloc.model.nets import check_train_config
    from youbotloc.model.train import side_paths, train
    check_train_config(cfg, cfg.train)
    if args.threads:
        torch.set_num_threads(args.threads)
    res = train(args.dataset, args.out, cfg.train, resume=args.resume, overwrite=args.overwrite,
                auto_input_size=not input_size_given(cfg))
    side = side_paths(res.model_path)
    print(f"best epoch {res.best_epoch}: the saved model on the select frames "
          f"{res.val_pos_err_m:.3f} m, {res.val_yaw_err_deg:.2f} deg "
          f"(loss {res.best_val_loss:.3f}); "
          f"{res.epochs_run} epochs in {res.seconds:.0f} s"
          f"{', stopped early' if res.stopped_early else ''}")
    print(f"model: {res.model_path}\nlog: {side['log']}"
          + (f"\ncurves: {side['curves']}" if side["curves"].is_file() else ""))
    return 0
