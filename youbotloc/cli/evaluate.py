"""``youbotloc evaluate MODEL DATASET``: errors against ground truth and the lookup baseline."""

from __future__ import annotations

import argparse
from pathlib import Path

from youbotloc.cli.common import config_from_args
from youbotloc.config.evaluate import EvaluateConfig
from youbotloc.config.flags import add_section_flags
from youbotloc.config.localize import LocalizerConfig
from youbotloc.config.runtime import ViewerConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate", help="measure a model's errors on a dataset, beside a lookup baseline",
        description="Run MODEL on the test rows of DATASET's split (or every frame of another "
                    "dataset) and report position and yaw errors (mean, median, std, "
                    "percentiles, shares within 5 cm/2 deg, 5 cm/5 deg and 10 cm/5 deg) beside "
                    "a nearest-neighbour lookup of the split's fit rows (train + select). With "
                    "--map, also the geometric localizer and the single-frame fusion on the "
                    "same rows, and evaluation.mcap: every test frame with its matches, the "
                    "truth and each path's pose, for Foxglove (docs/views.md). Writes "
                    "report.json, predictions.csv and plots to --out.")
    p.add_argument("model", help="model file (.pt, or an exported .onnx)")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--reference", metavar="DATASET",
                   help="with --split all: the training dataset, used as the lookup database")
    p.add_argument("--out", metavar="DIR", help="report folder (default: MODEL.eval/, e.g. "
                                                "models/lab.pt.eval/)")
    p.add_argument("--predictions", metavar="CSV",
                   help="write the per-frame predictions and errors here (default: "
                        "OUT/predictions.csv)")
    p.add_argument("--map", metavar="MAP", dest="map_path",
                   help="a map file (youbotloc map build): also score the geometric "
                        "localizer and the fusion on the same rows")
    p.add_argument("--mcap", metavar="FILE",
                   help="with --map: write the views here (default: OUT/evaluation.mcap "
                        "while evaluate.views is on; needs the viewer extra)")
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    add_section_flags(p, EvaluateConfig, ("evaluate",))
    add_section_flags(p, LocalizerConfig, ("localizer",),
                      title="localizer settings with --map (flags override the config file)")
    add_section_flags(p, ViewerConfig, ("runtime", "viewer"), prefix="viewer-",
                      skip=("address", "jpeg_rate_hz"),
                      title="the views in evaluation.mcap (runtime.viewer; every frame is "
                            "imaged)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from youbotloc.evaluate.model import evaluate
    from youbotloc.evaluate.report import format_report
    cfg = config_from_args(args)
    out = Path(args.out) if args.out else Path(args.model + ".eval")
    ev = evaluate(args.model, args.dataset, cfg.evaluate, reference=args.reference,
                  out_dir=out, map_path=args.map_path, predictions=args.predictions,
                  localizer=cfg.localizer, mcap=args.mcap, viewer=cfg.runtime.viewer)
    if args.json:
        print(json.dumps(ev.report, indent=1, sort_keys=True))
    else:
        print(format_report(ev.report))
        print(f"report: {out / 'report.json'}\npredictions: "
              f"{args.predictions or out / 'predictions.csv'}")
        if ev.views is not None:
            print(f"views: {ev.views} (Foxglove: open it with deploy/foxglove/youbotloc.json)")
    return 0
