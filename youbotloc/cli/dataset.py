"""``youbotloc dataset``: build a labelled dataset from sessions, import an image sequence with
poses, show a dataset or session."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from youbotloc.cli.common import config_from_args
from youbotloc.config.dataset import (
    DatasetBuildConfig,
    ExternalLabelsConfig,
    ImportConfig,
    SplitConfig,
)
from youbotloc.config.flags import add_section_flags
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
    b.add_argument("--labels-file", metavar="FILE",
                   help="external pose log: CSV, TUM trajectory, or a bag (with --label-topic)")
    b.add_argument("--keep", action="append", default=[], metavar="START:END",
                   help="keep only frames in this window (s since the session's first frame; "
                        "repeatable), e.g. --keep 0:1200 for the first 20 minutes")
    b.add_argument("--drop", action="append", default=[], metavar="START:END",
                   help="drop frames in this window (repeatable)")
    b.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    add_section_flags(b, DatasetBuildConfig, ("dataset_build",),
                      renamed={"label_source": "labels"}, deprecated={"tolerance": "tolerance_s"})
    add_section_flags(b, ExternalLabelsConfig, ("dataset_build", "external"),
                      renamed={"format": "labels-format", "topic": "label-topic",
                               "clock": "labels-clock", "time_offset_s": "labels-offset-s",
                               "frame": "labels-frame"},
                      deprecated={"labels-offset": "time_offset_s"})
    _split_flags(b, ("dataset_build", "split"))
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
    m.add_argument("--depth", metavar="DIR|GLOB", help="16-bit depth PNGs, matched by time")
    m.add_argument("--depth-pattern", metavar="GLOB", help="only depth files whose name "
                   "matches (default *.png)")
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
    m.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    add_section_flags(m, ImportConfig, ("dataset_import",),
                      deprecated={"depth-scale": "depth_scale_m", "max-dt": "max_dt_s"})
    _split_flags(m, ("dataset_import", "split"))
    m.set_defaults(func=run_import)
    i = dsub.add_parser("info", help="summary of a dataset or a session folder")
    i.add_argument("path", metavar="DATASET|SESSION")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=run_info)


def _split_flags(p: argparse.ArgumentParser, section: tuple[str, ...]) -> None:
    add_section_flags(p, SplitConfig, section,
                      renamed={"pattern": "split-pattern", "offset": "split-offset"})


def run_import(args: argparse.Namespace) -> int:
    from youbotloc.dataset.importer import (
        import_dataset,
        parse_distortion,
        parse_gravity,
        parse_intrinsics,
        parse_transform,
        parse_up,
    )

    cfg = config_from_args(args).dataset_import
    if args.tum_rgbd and args.images:
        raise UsageError("give IMAGES or --tum-rgbd, not both")
    up = parse_up(args.up) if args.up else parse_gravity(args.gravity) if args.gravity else None
    summary = import_dataset(
        args.out, cfg, images=args.images, pattern=args.pattern, poses=args.poses,
        tum_rgbd=args.tum_rgbd, depth=args.depth, depth_pattern=args.depth_pattern,
        intrinsics=parse_intrinsics(args.intrinsics) if args.intrinsics else None,
        distortion=parse_distortion(args.distortion) if args.distortion else None,
        t_color_depth=parse_transform(args.depth_to_color, "--depth-to-color")
        if args.depth_to_color else None,
        up=up, overwrite=args.overwrite)
    print(summary.format())
    return 0


def run_build(args: argparse.Namespace) -> int:
    from youbotloc.dataset.build import Window, build_dataset
    from youbotloc.dataset.labels import ExternalLabels

    full = config_from_args(args)
    cfg = full.dataset_build
    external = (ExternalLabels.from_config(Path(args.labels_file), cfg.external)
                if args.labels_file else None)
    windows = [Window.parse(w, True) for w in args.keep] + \
        [Window.parse(w, False) for w in args.drop]
    summary = build_dataset(args.sessions, args.out, cfg, external=external, windows=windows,
                            overwrite=args.overwrite,
                            clock_outlier_sigma=full.timesync.outlier_sigma)
    if cfg.label_source == "auto":
        print(f"label source: {summary.label_source}")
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
