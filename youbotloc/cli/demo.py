"""``youbotloc demo``: the whole pipeline on the simulated youBot, no hardware, no network."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from youbotloc.cli.common import config_from_args, number
from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="run the whole pipeline on the simulated youBot",
        description="Bring the simulated arm to its viewing pose, record a stereo session in "
                    "virtual time, build a labelled dataset, train the pose CNN, build a stereo "
                    "map from the split's fit rows, evaluate the CNN, the map localizer and the "
                    "lookup baseline on the test rows, and run the live runtime with the full "
                    "localizer (CNN + map + fusion with odometry). Under 10 minutes on a 2-core "
                    "CPU; --quick takes about one.")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for every artefact, refused if not empty (default: "
                        "./demo-output, or demo-output-2, -3... when that exists)")
    p.add_argument("--quick", action="store_true", help="one-minute smoke version")
    p.add_argument("--overwrite", action="store_true", help="reuse a non-empty --out folder")
    p.add_argument("--seed", type=number(int, min=0, max=2**32 - 1), default=0,
                   help="simulation and training seed")
    p.add_argument("--arch", default="thesis",
                   help="network to train: thesis (the thesis's CNN, default), cnn_bn, hybrid "
                        "(the best on the time-block split; about 2 minutes longer)")
    p.add_argument("--no-map", action="store_true",
                   help="the CNN-only pipeline: no right eye, no map, live runs with fusion "
                        "off and on")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from youbotloc.demo import DemoSettings, format_report, run_demo
    from youbotloc.model.nets import ARCHITECTURES

    if args.arch not in ARCHITECTURES:
        raise UsageError(f"--arch {args.arch!r}: unknown network (choose from "
                         f"{', '.join(sorted(ARCHITECTURES))})")
    settings = DemoSettings.quick() if args.quick else DemoSettings.full()
    settings = dataclasses.replace(settings, seed=args.seed, architecture=args.arch,
                                   augment=args.arch != "thesis", localizer=not args.no_map)
    cfg = config_from_args(args) if args.config else None
    out = args.out
    if out is None:
        # a second demo run must not fail on (or lose) the first one's output
        out = Path("demo-output")
        n = 2
        while out.exists() and any(out.iterdir()) and not args.overwrite:
            out = Path(f"demo-output-{n}")
            n += 1
    report = run_demo(out, settings, config=cfg, log=sys.stdout, overwrite=args.overwrite)
    print(format_report(report))
    return 0
