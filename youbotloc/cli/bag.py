"""``youbotloc bag``: export a session to a ROS 2 bag (MCAP), import ROS 1/2 bags."""

from __future__ import annotations

import argparse
from pathlib import Path

from youbotloc.cli.common import config_from_args
from youbotloc.config.flags import add_section_flags
from youbotloc.config.runtime import ViewerConfig
from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bag", help="export sessions to ROS 2 bags (MCAP) and import bags",
                       description="Convert between youbotloc sessions and ROS bags.")
    bsub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    e = bsub.add_parser("export", help="session -> ROS 2 bag (MCAP storage)")
    e.add_argument("session", metavar="SESSION")
    e.add_argument("--out", required=True, metavar="FILE.mcap",
                   help="one .mcap file, or a folder name for a rosbag2 bag")
    e.add_argument("--raw", action="store_true",
                   help="sensor_msgs/Image (bgr8) instead of CompressedImage")
    e.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    e.add_argument("--map", metavar="MAP", dest="map_path", type=Path,
                   help="add the map as the Foxglove views' scene (/map/scene, /map/points), "
                        "with the session's ground truth (/pose/truth); needs the viewer extra")
    e.add_argument("--poses", metavar="JSONL", type=Path,
                   help="add the poses of a run over this session (run --jsonl, replaying it "
                        "with timestamps: source) on the views' topics (/pose/*, /trail/*, "
                        "/eval/error against the ground truth); needs the viewer extra")
    add_section_flags(e, ViewerConfig, ("runtime", "viewer"), prefix="viewer-",
                      only=("trail_length", "trail_rate_hz", "scene_max_points"),
                      title="the views with --map/--poses (runtime.viewer)")
    e.set_defaults(func=run_export)
    i = bsub.add_parser("import", help="ROS 1 .bag / ROS 2 bag -> session")
    i.add_argument("bag", metavar="BAG", help=".bag file, rosbag2 folder, or .mcap file")
    i.add_argument("--out", required=True, metavar="SESSION", help="new session folder")
    i.add_argument("--image-topic", required=True, metavar="T")
    i.add_argument("--odom-topic", required=True, metavar="T",
                   help="nav_msgs/Odometry (or a pose topic): the wheel odometry")
    i.add_argument("--label-topic", metavar="T",
                   help="a pose topic used as labels (ZED visual odometry, motion capture)")
    i.add_argument("--arm-pose", default="viewing", metavar="NAME",
                   help="the arm pose during that recording, from arm_poses (default viewing)")
    i.set_defaults(func=run_import)
    t = bsub.add_parser("topics", help="list a bag's topics and types")
    t.add_argument("bag", metavar="BAG")
    t.set_defaults(func=run_topics)


def run_export(args: argparse.Namespace) -> int:
    from youbotloc.record.bag import require_bag
    from youbotloc.record.bag_export import (
        SessionTrack,
        ViewsWriter,
        export_session,
        read_poses,
    )
    cfg = config_from_args(args)
    geometry = poses = None
    views: ViewsWriter | None = None
    if args.map_path is not None or args.poses is not None:  # all checked before any work
        from youbotloc.views.topics import require_sdk
        require_bag("bag export")
        require_sdk()
        if args.poses is not None:
            poses = read_poses(args.poses)
        if args.map_path is not None:
            from youbotloc.localize.localizer import MapLocalizer
            loc = MapLocalizer.open(args.map_path)
            try:
                geometry = loc.geometry()
            finally:
                loc.close()
        from youbotloc.views.writer import write_track

        def write_views(path: Path, track: SessionTrack) -> dict[str, int]:
            return write_track(path, track.truth, track.poses, geometry, track.start_ns,
                               cfg.runtime.viewer)
        views = write_views
    s = export_session(args.session, args.out, raw=args.raw, overwrite=args.overwrite,
                       poses=poses, views=views)
    counts = ", ".join(f"{n} {k}" for k, n in s.messages.items() if not k.startswith("views "))
    sent = {k: n for k, n in s.messages.items() if k.startswith("views ")}
    if sent:
        counts += f"; views: {sum(sent.values()):,} messages on {len(sent)} topics"
    print(f"{s.out}: {counts}")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from youbotloc.record.bag import import_bag
    cfg = config_from_args(args)
    if args.arm_pose not in cfg.arm_poses:
        raise UsageError(f"--arm-pose {args.arm_pose!r}: not in arm_poses "
                         f"({', '.join(cfg.arm_poses)})")
    m = cfg.camera_mount
    s = import_bag(args.bag, args.out, image_topic=args.image_topic,
                   odom_topic=args.odom_topic, label_topic=args.label_topic,
                   arm_q=cfg.arm_poses[args.arm_pose],
                   camera_mount={"xyz": list(m.xyz), "rpy": list(m.rpy)})
    print(f"{s.out}: {s.frames} frames, {s.odometry} odometry samples, {s.labels} labels")
    return 0


def run_topics(args: argparse.Namespace) -> int:
    from youbotloc.record.bag import list_topics
    for topic, mtype, n in list_topics(args.bag):
        print(f"{topic}\t{mtype}\t{n}")
    return 0
