"""``youbotloc demo``: the whole pipeline on the simulated youBot, no hardware, no network."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from youbotloc.cli.common import config_from_args
from youbotloc.config import Config
from youbotloc.config.demo import PRESETS, DemoConfig
from youbotloc.config.flags import add_section_flags
from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="run the whole pipeline on the simulated youBot",
        description="Bring the simulated arm to its viewing pose, record a stereo session in "
                    "virtual time, build a labelled dataset, train the pose CNN, build a stereo "
                    "map from the split's fit rows, evaluate the CNN, the map localizer and the "
                    "lookup baseline on the test rows, and run the live runtime with the full "
                    "localizer (CNN + map + fusion with odometry). Under 10 minutes on a 2-core "
                    "CPU; --quick takes about one. The sizes are the config's demo: section; "
                    "a preset sets them over the file, the flags below over both.")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for every artefact, refused if not empty (default: "
                        "./demo-output, or demo-output-2, -3... when that exists)")
    presets = p.add_mutually_exclusive_group()
    presets.add_argument("--quick", action="store_true",
                         help="one-minute smoke version (the quick preset)")
    presets.add_argument("--preset", choices=sorted(PRESETS),
                         help="the sizes of one preset: full (the default sizes), quick, "
                              "accuracy (bench/accuracy.py's)")
    p.add_argument("--overwrite", action="store_true", help="reuse a non-empty --out folder")
    add_section_flags(p, DemoConfig, ("demo",),
                      renamed={"architecture": "arch", "localizer": "map"})
    p.set_defaults(func=run)


def demo_config_from_args(args: argparse.Namespace) -> Config:
    """The config with the preset (``--quick``, ``--preset``) set over the file and the
    derived flags over both."""
    preset = "quick" if args.quick else args.preset or "full"
    flag = "--quick" if args.quick else f"--preset {preset}"
    return config_from_args(args, [(("demo", k), v, flag) for k, v in PRESETS[preset].items()])


def run(args: argparse.Namespace) -> int:
    from youbotloc.demo import format_report, run_demo
    from youbotloc.model.nets import ARCHITECTURES

    cfg = demo_config_from_args(args)
    if cfg.demo.architecture not in ARCHITECTURES:
        raise UsageError(f"--arch {cfg.demo.architecture!r}: unknown network (choose from "
                         f"{', '.join(sorted(ARCHITECTURES))})")
    out = args.out
    if out is None:
        # a second demo run must not fail on (or lose) the first one's output
        out = Path("demo-output")
        n = 2
        while out.exists() and any(out.iterdir()) and not args.overwrite:
            out = Path(f"demo-output-{n}")
            n += 1
    report = run_demo(out, cfg.demo, config=cfg, log=sys.stdout, overwrite=args.overwrite)
    print(format_report(report))
    return 0
