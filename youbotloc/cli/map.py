"""``youbotloc map build|info|localize``: the feature map for geometric localization."""

from __future__ import annotations

import argparse
from pathlib import Path

from youbotloc.cli.common import config_from_args, number
from youbotloc.config.flags import add_section_flags
from youbotloc.config.localize import CalibrationConfig, LocalizerConfig, MapConfig
from youbotloc.config.parse import to_plain
from youbotloc.config.runtime import ViewerConfig
from youbotloc.errors import UsageError
from youbotloc.localize.calibrate import describe


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "map", help="build, inspect and test the feature map for geometric localization",
        description="Build a map of keyframes with 3D local features from a dataset's fit rows "
                    "(train + select of a split, never test), show what a map holds, or "
                    "localize a dataset's test rows against it. See docs/localize.md.")
    msub = p.add_subparsers(dest="map_command", metavar="COMMAND", required=True)

    b = msub.add_parser("build", help="build a map from a dataset's fit rows",
                        description="Keyframes, local features and a 3D point per feature "
                                    "(depth images, else the stereo right eye, else two-view "
                                    "triangulation), from the fit rows of --split.")
    b.add_argument("dataset", help="dataset folder")
    b.add_argument("--out", required=True, metavar="MAP", help="map file to write (.npz)")
    b.add_argument("--split", default="time_block", choices=["time_block", "random", "all"],
                   help="build from this split's fit rows (all: every row; such a map cannot "
                        "be scored on this dataset)")
    b.add_argument("--overwrite", action="store_true", help="replace an existing map file")
    b.add_argument("--mcap", metavar="FILE", type=Path,
                   help="also write the map as a Foxglove scene to this MCAP file: keyframes "
                        "on /map/scene, points on /map/points (docs/views.md; needs the "
                        "viewer extra; an existing file is refused)")
    add_section_flags(b, MapConfig, ("map",),
                      deprecated={"keyframe-dist": "keyframe_dist_m",
                                  "keyframe-angle": "keyframe_angle_deg"})
    add_section_flags(b, CalibrationConfig, ("map", "calibration"), prefix="calib-")
    add_section_flags(b, LocalizerConfig, ("localizer",), prefix="loc-",
                      only=("n_features", "top_k", "places", "ratio", "ransac_iters",
                            "ransac_method"),
                      title="localizer settings the calibration runs with (the same at "
                            "run time; flags override the config file)")
    add_section_flags(b, ViewerConfig, ("runtime", "viewer"), prefix="viewer-",
                      only=("scene_max_points",), title="the scene with --mcap (runtime.viewer)")
    b.set_defaults(func=run_build)

    i = msub.add_parser("info", help="what a map holds and what it was built from")
    i.add_argument("map", help="map file")
    i.add_argument("--sha256", metavar="HEX", help="refuse unless the file has this hash")
    i.set_defaults(func=run_info)

    lo = msub.add_parser("localize", help="localize a dataset's test rows with a map",
                         description="Localize each test row of --split (single frames, no "
                                     "prior) and print geometric statistics: mean, median, "
                                     "p95, shares within 5 cm / 5 deg and 3 cm / 1 deg, wrong "
                                     "fixes accepted (> 0.3 m) and rejections by reason.")
    lo.add_argument("map", help="map file")
    lo.add_argument("dataset", help="dataset folder")
    lo.add_argument("--split", default="time_block", choices=["time_block", "random"])
    lo.add_argument("--every", type=number(int, min=1, max=1_000_000), default=1, metavar="N",
                    help="every N-th test row")
    lo.add_argument("--json", action="store_true", help="print the statistics as JSON")
    add_section_flags(lo, LocalizerConfig, ("localizer",))
    lo.set_defaults(func=run_localize)


def run_build(args: argparse.Namespace) -> int:
    import numpy as np

    from youbotloc.dataset.format import Dataset
    from youbotloc.localize.map import build_map

    cfg = config_from_args(args)  # every setting checked before any work
    if args.mcap is not None:
        from youbotloc.views.topics import check_new_recording
        check_new_recording(args.mcap, "the map's scene")
    ds = Dataset.open(args.dataset)
    if args.split == "all":
        rows, select = np.arange(len(ds)), None
    else:
        sp = ds.split(args.split)
        rows, select = sp.fit_rows, sp.select
    info = build_map(ds, rows, Path(args.out), config=cfg.map, split_kind=args.split,
                     overwrite=args.overwrite, select_rows=select, localizer=cfg.localizer)
    print(info.describe())
    for line in describe(info.calibration):
        print(line)
    print(f"build time {info.seconds_per_1000_frames:.1f} s per 1000 frames")
    if args.mcap is not None:
        _write_scene(Path(args.out), args.mcap, cfg.runtime.viewer)
    return 0


def _write_scene(map_path: Path, mcap: Path, viewer: ViewerConfig) -> None:
    """The map's keyframes and points as the views' scene, in one MCAP file (atomic)."""
    from youbotloc.localize.localizer import MapLocalizer
    from youbotloc.views.writer import McapViews

    loc = MapLocalizer.open(map_path)
    try:
        geometry = loc.geometry()
    finally:
        loc.close()
    with McapViews(mcap, viewer) as views:
        views.open(offline=True, t_base_cam=None)
        views.on_map(geometry)
    print(f"scene: {mcap} ({len(geometry.keyframes)} keyframes, "
          f"{min(len(geometry.points), viewer.scene_max_points)} of {len(geometry.points)} "
          "points; Foxglove: open it with deploy/foxglove/youbotloc.json)")


def run_info(args: argparse.Namespace) -> int:
    from youbotloc.localize.localizer import MapLocalizer

    loc = MapLocalizer.open(args.map, expect_sha256=args.sha256)
    m = loc.meta
    d = m.get("dataset") or {}
    rows = loc.rows
    print(f"map {args.map}: format {m.get('format')} v{m.get('version')}, sha256 {loc.sha256}")
    print(f"  built {m.get('built_utc')} from {d.get('path')} (manifest sha256 "
          f"{str(d.get('manifest_sha256'))[:16]}...), split {m.get('split_kind')}, "
          f"{rows.size} rows")
    print(f"  {loc.keyframes} keyframes, {loc.points} points, {m.get('features')} features, "
          f"3D from {m.get('depth_source')}, image {loc.image_size[0]}x{loc.image_size[1]}, "
          f"label frame {loc.label_frame}"
          + (", lens distortion undistorted" if loc.distortion is not None else ""))
    for line in describe(loc.calibration):
        print("  " + line)
    return 0


def run_localize(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from youbotloc.dataset.format import Dataset
    from youbotloc.evaluate.map import fix_stats, format_stats, localize_rows
    from youbotloc.localize.localizer import MapLocalizer

    cfg = config_from_args(args)
    ds = Dataset.open(args.dataset)
    rows = ds.split(args.split).test[:: args.every]
    if rows.size == 0:
        raise UsageError(f"split {args.split!r} has no test rows")
    loc = MapLocalizer.open(args.map, config=cfg.localizer)
    fixes = localize_rows(loc, ds, rows)
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    stats = fix_stats(fixes, truth)
    stats["gates"] = to_plain(loc.gates)
    stats["calibration"] = loc.calibration
    if args.json:
        print(json.dumps(stats, indent=1, sort_keys=True))
    else:
        print(f"{args.map} on {rows.size} test rows of {args.dataset} ({args.split}), "
              "single frames, no prior:")
        print(format_stats(stats))
        for line in describe(loc.calibration):
            print(line)
        if cfg.localizer.overrides():
            print("gates set by the config or flags: " + ", ".join(
                f"{k} {v}" for k, v in cfg.localizer.overrides().items()))
    return 0
