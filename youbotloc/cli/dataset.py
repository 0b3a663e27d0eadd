"""``youbotloc dataset``: build a labelled dataset from sessions; show a dataset or session."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="build labelled datasets from sessions",
                       description="Turn recorded sessions into a labelled dataset.")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    b = dsub.add_parser(
        "build", help="label every frame and write a dataset folder",
        description="Each frame gets the pose interpolated at its (clock-corrected) capture "
                    "time; frames outside the label log or across a label gap are rejected.")
    b.add_argument("sessions", nargs="+", metavar="SESSION")
    b.add_argument("--out", required=True, metavar="DATASET")
    b.add_argument("--labels", default="auto",
                   choices=("auto", "ground_truth", "odometry", "external"),
                   help="label source (auto: ground truth when every session has it, else "
                        "wheel odometry)")
    b.add_argument("--labels-file", metavar="FILE",
                   help="external pose log: CSV, TUM trajectory, or a bag (with --label-topic)")
    b.add_argument("--labels-format", default="auto", choices=("auto", "csv", "tum", "bag"))
    b.add_argument("--label-topic", metavar="T", help="pose topic in a --labels-file bag")
    b.add_argument("--labels-clock", default="host_mono",
                   choices=("host_mono", "host_realtime", "bag"),
                   help="clock of the external times (default host_mono, the frames' clock)")
    b.add_argument("--labels-offset", type=float, default=0.0, metavar="S",
                   help="seconds added to external label times")
    b.add_argument("--labels-frame", default="base", choices=("base", "camera"),
                   help="what the external poses locate (default base)")
    b.add_argument("--base-frame", action="store_true",
                   help="keep base-centre poses (default: move them to the camera)")
    b.add_argument("--image-size", metavar="WxH", help="store images resized, e.g. 336x188")
    b.add_argument("--keep", action="append", default=[], metavar="START:END",
                   help="keep only frames in this window (s since the session's first frame; "
                        "repeatable), e.g. --keep 0:1200 for the first 20 minutes")
    b.add_argument("--drop", action="append", default=[], metavar="START:END",
                   help="drop frames in this window (repeatable)")
    b.add_argument("--tolerance", type=float, default=0.1, metavar="S",
                   help="largest gap between the label samples around a frame (default 0.1)")
    b.add_argument("--no-time-correction", action="store_true",
                   help="use remote stamps uncorrected (for comparison only)")
    b.add_argument("--select-fraction", type=float, default=0.1,
                   help="random split: share of frames that select the model (default 0.1)")
    b.add_argument("--test-fraction", type=float, default=0.1,
                   help="random split: share of frames kept for the test (default 0.1)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--split-pattern", default=None, metavar="ROLE:LEN,...",
                   help="time-block split: one period of segments, e.g. "
                        "train:160,skip:10,test:30 (frames) or train:60s,skip:2s,select:14s,"
                        "skip:2s,test:20s,skip:2s (seconds; the default)")
    b.add_argument("--split-offset", type=float, default=0.0,
                   help="shift the split pattern's start (its unit)")
    b.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    b.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    b.set_defaults(func=run_build)
    i = dsub.add_parser("info", help="summary of a dataset or a session folder")
    i.add_argument("path", metavar="DATASET|SESSION")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=run_info)


def run_build(args: argparse.Namespace) -> int:
    from youbotloc.dataset.build import Window, build_dataset, parse_image_size
    from youbotloc.dataset.format import DEFAULT_BLOCK_PATTERN, parse_block_pattern
    from youbotloc.dataset.labels import ExternalLabels
    from youbotloc.errors import UsageError
    from youbotloc.record.session import Session

    label = args.labels
    if args.labels_file and label == "auto":
        label = "external"
    if label == "auto":
        sessions = [Session.open(p) for p in args.sessions]
        label = "ground_truth" if all(s.ground_truth is not None and s.ground_truth["t_ns"].size
                                      for s in sessions) else "odometry"
        print(f"label source: {label}")
    external = None
    if label == "external":
        if not args.labels_file:
            raise UsageError("--labels external needs --labels-file")
        external = ExternalLabels(Path(args.labels_file), args.labels_format, args.label_topic,
                                  args.labels_clock, args.labels_offset, args.labels_frame)
    windows = [Window.parse(w, True) for w in args.keep] + \
        [Window.parse(w, False) for w in args.drop]
    summary = build_dataset(
        args.sessions, args.out, label_source=label, external=external,
        to_camera=not args.base_frame,
        image_size=parse_image_size(args.image_size) if args.image_size else None,
        windows=windows, tolerance_s=args.tolerance, overwrite=args.overwrite,
        time_correction=not args.no_time_correction, select_fraction=args.select_fraction,
        test_fraction=args.test_fraction, seed=args.seed,
        split_pattern=parse_block_pattern(args.split_pattern or DEFAULT_BLOCK_PATTERN,
                                          offset=args.split_offset),
        plot=not args.no_plot)
    print(summary.format())
    return 0


def run_info(args: argparse.Namespace) -> int:
    from youbotloc.dataset.format import MANIFEST_FILE, Dataset
    from youbotloc.record.session import Session
    p = Path(args.path)
    if (p / MANIFEST_FILE).is_file():
        d = Dataset.open(p)
        tb = d.split("time_block")
        rs = d.split("random")
        info = {"dataset": str(p), "frames": len(d), "image": d.manifest.get("image"),
                "label_source": d.manifest.get("label_source"),
                "label_frame": d.manifest.get("label_frame"),
                "counts": d.manifest.get("counts"),
                "splits": {k: {"train": len(s.train), "select": len(s.select),
                               "test": len(s.test)}
                           for k, s in (("time_block", tb), ("random", rs))},
                "sessions": [s.get("name") for s in d.manifest.get("sessions", [])],
                "manifest_sha256": d.manifest_hash}
    else:
        s = Session.open(p)
        info = s.summary()
        info["events"] = len(s.events())
        info["clock_measurements"] = len(s.clock_measurements())
    if args.json:
        print(json.dumps(info, indent=1, default=str))
    else:
        for k, v in info.items():
            print(f"{k}: {v}")
    return 0
