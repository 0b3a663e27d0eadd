"""``youbotloc train DATASET --out MODEL``: fit the pose network (torch imported lazily)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging

from youbotloc.cli.common import config_from_args, number
from youbotloc.config import parse_mapping
from youbotloc.config.flags import add_section_flags
from youbotloc.config.train import TrainConfig
from youbotloc.errors import UsageError
from youbotloc.types import parse_size

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train", help="train the pose network on a dataset",
        description="Train the pose CNN on DATASET and write the best checkpoint to MODEL "
                    "(plus MODEL.last.pt to resume, MODEL.log.csv and MODEL.curves.png). "
                    "Settings come from the config's train: section; options override them.")
    p.add_argument("dataset", help="dataset folder (youbotloc dataset build)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.pt)")
    p.add_argument("--arch", dest="architecture", help="architecture (thesis, cnn_bn, "
                   "efficientnet_lite0, hybrid)")
    p.add_argument("--arch-params", metavar="JSON", help='architecture parameters, e.g. '
                   '\'{"pool": "global"}\'')
    p.add_argument("--input-size", metavar="WxH", help="network input size")
    p.add_argument("--yaw-encoding", choices=["degrees", "cos_sin"])
    p.add_argument("--split", choices=["time_block", "random"])
    p.add_argument("--augment", action=argparse.BooleanOptionalAction, default=None,
                   help="photometric and small geometric augmentation")
    p.add_argument("--freeze-backbone", dest="freeze_backbone",
                   action=argparse.BooleanOptionalAction, default=None,
                   help="compute the pretrained backbone's features once and train only the head "
                        "(efficientnet_lite0: minutes instead of hours on a CPU); "
                        "--no-freeze-backbone fine-tunes end to end")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p.add_argument("--resume", action="store_true", help="continue from MODEL.last.pt")
    p.add_argument("--overwrite", action="store_true", help="replace an existing MODEL")
    p.add_argument("--threads", type=number(int, min=0, max=256), default=0,
                   help="CPU threads for torch (default: torch's choice)")
    add_section_flags(p, TrainConfig, ("train",),
                      only=("epochs", "batch_size", "learning_rate", "patience", "workers",
                            "seed"), renamed={"learning_rate": "lr"})
    p.set_defaults(func=run)


def train_config(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The ``train:`` section with command-line overrides applied (and checked: the numeric
    flags are derived from the section, the others checked by parsing it again)."""
    cfg = config_from_args(args).train
    over = {k: getattr(args, k) for k in ("architecture", "yaw_encoding", "split", "augment",
                                          "device", "freeze_backbone")
            if getattr(args, k, None) is not None}
    if args.input_size:
        over["input_width"], over["input_height"] = parse_size(
            args.input_size, what="--input-size", min_side=16)
    if args.arch_params:
        try:
            ap = json.loads(args.arch_params)
        except json.JSONDecodeError as err:
            raise UsageError(f"--arch-params: not valid JSON: {err}") from err
        if not isinstance(ap, dict):
            raise UsageError("--arch-params: expected a JSON object")
        over["arch_params"] = ap
    if not over:
        return cfg
    return parse_mapping(type(cfg), {**dataclasses.asdict(cfg), **over}, "command line")


def input_size_given(args: argparse.Namespace) -> bool:
    """True when --input-size or the config file's train.input_width/height set the size."""
    if args.input_size:
        return True
    lines = config_from_args(args).source.lines
    return ("train", "input_width") in lines or ("train", "input_height") in lines


def run(args: argparse.Namespace) -> int:
    cfg = train_config(args)
    import torch

    from youbotloc.model.train import side_paths, train
    if args.threads:
        torch.set_num_threads(args.threads)
    res = train(args.dataset, args.out, cfg, resume=args.resume, overwrite=args.overwrite,
                auto_input_size=not input_size_given(args))
    side = side_paths(res.model_path)
    print(f"best epoch {res.best_epoch}: the saved model on the select frames "
          f"{res.val_pos_err_m:.3f} m, {res.val_yaw_err_deg:.2f} deg "
          f"(loss {res.best_val_loss:.3f}); "
          f"{res.epochs_run} epochs in {res.seconds:.0f} s"
          f"{', stopped early' if res.stopped_early else ''}")
    print(f"model: {res.model_path}\nlog: {side['log']}\ncurves: {side['curves']}")
    return 0
