"""``youbotloc dataset``: build a labelled dataset from sessions, import an image sequence with
poses, show a dataset or session."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from youbotloc.cli.common import number
from youbotloc.dataset import MAX_DT_S, MAX_FPS, MIN_FPS
from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="build labelled datasets from sessions or import one",
                       description="Turn recorded sessions into a labelled dataset, or import "
                                   "an image sequence with poses.")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    b = dsub.add_parser(
        "build", help="label every frame and write a dataset folder",
        description="Each frame gets the pose interpolated at its (clock-corrected) capture "
                    "time; frames outside the label log or across a label gap are rejected.")
    b.add_argument("sessions", nargs="+", metavar="SESSION")
    b.add_argument("--out", required=True, metavar="DATASET")
    b.add_argument("--labels", default="auto",
                   choices=("auto", "ground_truth", "odometry", "external"),
                   help="label source (auto: external with --labels-file; the simulator's "
                        "ground truth only for frames the simulator rendered; else wheel "
                        "odometry)")
    b.add_argument("--labels-file", metavar="FILE",
                   help="external pose log: CSV, TUM trajectory, or a bag (with --label-topic)")
    b.add_argument("--labels-format", default="auto", choices=("auto", "csv", "tum", "bag"))
    b.add_argument("--label-topic", metavar="T", help="pose topic in a --labels-file bag")
    b.add_argument("--labels-clock", default="host_mono",
                   choices=("host_mono", "host_realtime", "bag"),
                   help="clock of the external times (default host_mono, the frames' clock)")
    b.add_argument("--labels-offset", type=number(float, min=-1e9, max=1e9),
                   default=0.0, metavar="S",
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
    b.add_argument("--tolerance", type=number(float, gt=0, max=3600), default=0.1, metavar="S",
                   help="largest gap between the label samples around a frame (default 0.1)")
    b.add_argument("--no-time-correction", action="store_true",
                   help="use remote stamps uncorrected (for comparison only)")
    _split_options(b)
    b.set_defaults(func=run_build)

    m = dsub.add_parser(
        "import", help="an image sequence with poses (and depth) straight to a dataset",
        description="Import a folder (or glob) of frames with a pose log (CSV x/y/yaw, TUM "
                    "trajectory, or one 4x4 camera-to-world matrix per frame), or a TUM RGB-D "
                    "sequence folder. No simulated device is involved; frames and depth are "
                    "hard-linked or copied, never re-encoded.")
    m.add_argument("images", nargs="?", metavar="IMAGES",
                   help="image folder or glob ('seq/*.jpg'); not with --tum-rgbd")
    m.add_argument("--out", required=True, metavar="DATASET")
    m.add_argument("--tum-rgbd", metavar="DIR",
                   help="a TUM RGB-D sequence folder (rgb.txt, depth.txt, groundtruth.txt)")
    m.add_argument("--pattern", metavar="GLOB",
                   help="only frames whose name matches (e.g. 'rgb_*.png', so depth PNGs in "
                        "the same folder are not taken as colour frames)")
    m.add_argument("--poses", metavar="FILE|DIR",
                   help="pose log: CSV (t, x, y, yaw), TUM trajectory, or a folder of per-frame "
                        "4x4 camera-to-world matrices matched by file stem")
    m.add_argument("--poses-format", default="auto", choices=("auto", "csv", "tum", "matrices"))
    m.add_argument("--depth", metavar="DIR|GLOB", help="16-bit depth PNGs, matched by time")
    m.add_argument("--depth-pattern", metavar="GLOB", help="only depth files whose name "
                   "matches (default *.png)")
    m.add_argument("--depth-scale", type=number(float, gt=0, max=1.0), default=None, metavar="M",
                   help="metres per depth unit (TUM default 1/5000 = 0.0002; required with "
                        "--depth)")
    m.add_argument("--intrinsics", metavar="FILE|'fx fy cx cy'",
                   help="pinhole intrinsics in pixels: a text file with a 3x3 K or four numbers")
    m.add_argument("--distortion", metavar="FILE|'k1 k2 p1 p2 [k3 ...]'",
                   help="the colour camera's lens distortion, OpenCV order (4, 5, 8, 12 or 14 "
                        "coefficients; TUM fr1: '0.2624 -0.9531 -0.0054 0.0026 1.1633'); the "
                        "images are kept as they are and the map undistorts keypoints")
    m.add_argument("--depth-to-color", metavar="FILE|'16 numbers'",
                   help="the depth camera's pose in the colour camera (4x4 or 3x4, metres) "
                        "when the depth images are not registered to colour; the map "
                        "reprojects each depth image into the colour frame")
    up = m.add_mutually_exclusive_group()
    up.add_argument("--up", metavar="AXIS",
                    help="the pose log's up direction: x, -y, z (default), or three numbers")
    up.add_argument("--gravity", metavar="'gx gy gz'",
                    help="the gravity direction in the pose log's world frame (up = -gravity)")
    m.add_argument("--fps", type=number(float, min=MIN_FPS, max=MAX_FPS), default=None,
                   help="time frames by their name order at this rate (when file names carry "
                        "no timestamps)")
    m.add_argument("--max-dt", type=number(float, gt=0, max=MAX_DT_S), default=0.02, metavar="S",
                   help="largest frame-to-pose (and frame-to-depth) time difference "
                        "(default 0.02, as TUM's associate.py)")
    m.add_argument("--labels-frame", default="camera", choices=("base", "camera"),
                   help="what planar CSV poses locate (default camera)")
    _split_options(m)
    m.set_defaults(func=run_import)
    i = dsub.add_parser("info", help="summary of a dataset or a session folder")
    i.add_argument("path", metavar="DATASET|SESSION")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=run_info)


def _split_options(b: argparse.ArgumentParser) -> None:
    b.add_argument("--select-fraction", type=number(float, min=0, max=1), default=0.1,
                   help="random split: share of frames that select the model (default 0.1)")
    b.add_argument("--test-fraction", type=number(float, min=0, max=1), default=0.1,
                   help="random split: share of frames kept for the test (default 0.1)")
    b.add_argument("--seed", type=number(int, min=0, max=2**32 - 1), default=0,
                   help="random split seed (default 0)")
    b.add_argument("--split-pattern", default=None, metavar="ROLE:LEN,...",
                   help="time-block split: one period of segments, e.g. "
                        "train:160,skip:10,test:30 (frames) or train:60s,skip:2s,select:14s,"
                        "skip:2s,test:20s,skip:2s (seconds; the default)")
    b.add_argument("--split-offset", type=number(float, min=0, max=1e9), default=0.0,
                   help="shift the split pattern's start (its unit)")
    b.add_argument("--no-plot", action="store_true", help="skip trajectory.png")
    b.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")


def run_import(args: argparse.Namespace) -> int:
    from youbotloc.dataset.format import DEFAULT_BLOCK_PATTERN, parse_block_pattern
    from youbotloc.dataset.importer import (
        import_dataset,
        parse_distortion,
        parse_gravity,
        parse_intrinsics,
        parse_transform,
        parse_up,
    )

    if args.tum_rgbd and args.images:
        raise UsageError("give IMAGES or --tum-rgbd, not both")
    up = parse_up(args.up) if args.up else parse_gravity(args.gravity) if args.gravity else None
    summary = import_dataset(
        args.out, images=args.images, pattern=args.pattern, poses=args.poses,
        pose_format=args.poses_format, tum_rgbd=args.tum_rgbd, depth=args.depth,
        depth_pattern=args.depth_pattern, depth_scale_m=args.depth_scale,
        intrinsics=parse_intrinsics(args.intrinsics) if args.intrinsics else None,
        distortion=parse_distortion(args.distortion) if args.distortion else None,
        t_color_depth=parse_transform(args.depth_to_color, "--depth-to-color")
        if args.depth_to_color else None,
        up=up, fps=args.fps, max_dt_s=args.max_dt, labels_frame=args.labels_frame,
        split_pattern=parse_block_pattern(args.split_pattern or DEFAULT_BLOCK_PATTERN,
                                          offset=args.split_offset),
        select_fraction=args.select_fraction, test_fraction=args.test_fraction,
        seed=args.seed, overwrite=args.overwrite, plot=not args.no_plot)
    print(summary.format())
    return 0


def run_build(args: argparse.Namespace) -> int:
    from youbotloc.dataset.build import Window, build_dataset, parse_image_size
    from youbotloc.dataset.format import DEFAULT_BLOCK_PATTERN, parse_block_pattern
    from youbotloc.dataset.labels import ExternalLabels, auto_label_source
    from youbotloc.record.session import Session

    label = args.labels
    if label == "auto":
        label = auto_label_source([Session.open(p) for p in args.sessions],
                                  external=bool(args.labels_file))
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
    from youbotloc.dataset.format import GEOMETRY_FILE, MANIFEST_FILE, Dataset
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
                "source": d.manifest.get("source"),
                "intrinsics": d.intrinsics, "depth_scale_m": d.depth_scale_m,
                "stereo_baseline_m": d.stereo_baseline_m,
                "geometry": (d.root / GEOMETRY_FILE).is_file(),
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
