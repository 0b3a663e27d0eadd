"""``youbotloc record``: record a session (frames, odometry, joints, clock offsets, metadata)."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

from youbotloc.cli.common import config_from_args, number
from youbotloc.config.flags import add_section_flags
from youbotloc.config.recorder import RecorderConfig
from youbotloc.registry import DeviceContext
from youbotloc.signals import stop_on_signals

log = logging.getLogger(__name__)

#: the ``recorder:`` keys whose flag is not their derived name (the benchmarks use it too)
RENAMED = {"image_format": "format", "jpeg_quality": "quality"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record", help="record a session: frames, odometry, joints, clock offsets, metadata",
        description="Run the base, arm and camera of the set-up together and write a session "
                    "folder. Ctrl-C (SIGINT) or SIGTERM finishes cleanly within seconds; a "
                    "killed recording still builds into a dataset. A finite camera source "
                    "(replay) ends the recording when it ends.")
    p.add_argument("--out", metavar="SESSION",
                   help="new session folder (default: recorder.out_dir/session-UTCDATE-TIME)")
    p.add_argument("--duration", type=number(float, gt=0, max=1e9), metavar="S",
                   help="seconds to record (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--drive", default="none", metavar="PLAN",
                   help="drive the base: none (default), route (shuttle along sim.path_length_m"
                        "), or vel:VX,VY,WZ (m/s, m/s, rad/s)")
    p.add_argument("--no-base", action="store_true",
                   help="record without the base (camera, and arm unless --no-arm, only); a "
                        "replay camera never starts the simulated base")
    p.add_argument("--no-arm", action="store_true",
                   help="record without the arm; a replay camera never starts the simulated arm")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    add_section_flags(p, RecorderConfig, ("recorder",), renamed=RENAMED)
    p.set_defaults(func=run)


def _status_printer(quiet: bool) -> Any:
    if quiet:
        return None
    from youbotloc.record.status import format_status
    tty = sys.stderr.isatty()
    last = [0.0]

    def show(st: Any) -> None:
        line = format_status(st)
        if tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif time.monotonic() - last[0] >= 10.0:
            last[0] = time.monotonic()
            log.info("%s", line)
    return show


def run(args: argparse.Namespace) -> int:
    from youbotloc.record.recorder import record_session

    cfg = config_from_args(args)
    out = Path(args.out) if args.out else Path(cfg.recorder.out_dir) / time.strftime(
        "session-%Y%m%d-%H%M%S", time.gmtime())
    ctx = DeviceContext.for_config(cfg)
    stop = threading.Event()
    try:
        with stop_on_signals(stop):  # SIGINT/SIGTERM finish the session; a 2nd Ctrl-C gives up
            path = record_session(cfg, ctx, out, args.duration, drive=args.drive,
                                  status=_status_printer(args.quiet), stop=stop,
                                  base=not args.no_base, arm=not args.no_arm)
    finally:
        if not args.quiet and sys.stderr.isatty():
            print(file=sys.stderr)
    from youbotloc.record.session import Session
    sess = Session.open(path)
    summ = sess.summary()
    print(f"{path}: {sess.state}, {summ['frames']} frames, {summ['base_samples']} base samples, "
          f"{summ['joint_samples']} joint samples, {summ['duration_s']:.1f} s")
    return 0 if sess.state == "finished" else 1
