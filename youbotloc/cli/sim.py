"""``youbotloc sim``: run the simulated youBot for a while and print its state.

Prints, every ``--interval`` seconds of (virtual) time: the true base pose, wheel odometry and
their difference (drift), the arm joints, the camera's frame rate and drops, and the simulated
youBot PC's clock offset. ``--snapshot out.png`` writes the last camera frame.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from youbotloc import registry
from youbotloc.cli.common import config_from_args, number
from youbotloc.clock import Rate, participation, s_to_ns
from youbotloc.errors import DeviceIOError, UsageError
from youbotloc.files import check_output
from youbotloc.registry import DeviceContext


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim", help="run the simulated youBot and print its state",
        description="Run the simulated youBot (base on its route, arm, camera) for --seconds of "
                    "simulated time and print true pose, odometry, drift, arm joints, camera "
                    "fps and the youBot PC's clock offset.")
    p.add_argument("--seconds", type=number(float, gt=0, max=1e7), default=10.0,
                   help="simulated time to run (default 10)")
    p.add_argument("--interval", type=number(float, gt=0, max=1e7), default=1.0,
                   help="print the state every this many seconds (default 1)")
    p.add_argument("--rate", type=number(float, gt=0, max=2000), default=50.0,
                   help="base/arm read rate in Hz (default 50)")
    p.add_argument("--snapshot", metavar="PNG", type=Path,
                   help="write the last camera frame to this image file")
    p.add_argument("--force", action="store_true", help="overwrite an existing --snapshot file")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object per interval instead of text")
    p.set_defaults(func=run)


def _state(base_s: Any, arm_s: Any, cam: Any, world: Any, t_rel_s: float,
           wall_s: float) -> dict[str, Any]:
    truth, odom = base_s.ground_truth, base_s.odometry
    dyaw = math.remainder(odom.yaw - truth.yaw, 2 * math.pi)
    st = cam.stats
    return {
        "t_s": round(t_rel_s, 3),
        "true": {"x": truth.x, "y": truth.y, "yaw_deg": math.degrees(truth.yaw)},
        "odom": {"x": odom.x, "y": odom.y, "yaw_deg": math.degrees(odom.yaw)},
        "drift": {"xy_m": math.hypot(odom.x - truth.x, odom.y - truth.y),
                  "yaw_deg": math.degrees(dyaw)},
        "distance_m": world.base.distance_m,
        "arm_rad": list(arm_s.position_rad),
        "camera": {"frames": st.new, "dropped": st.dropped,
                   "fps": st.new / t_rel_s if t_rel_s > 0 else 0.0},
        "remote_offset_ms": world.true_offset_ns(base_s.ground_truth_t_ns) / 1e6,
        "wall_s": round(wall_s, 3),
    }


def _line(s: dict[str, Any]) -> str:
    t, o, d = s["true"], s["odom"], s["drift"]
    arm = " ".join(f"{q:6.3f}" for q in s["arm_rad"])
    return (f"t={s['t_s']:7.2f}s  true ({t['x']:6.2f}, {t['y']:5.2f}, {t['yaw_deg']:7.1f}deg)  "
            f"odom ({o['x']:6.2f}, {o['y']:5.2f}, {o['yaw_deg']:7.1f}deg)  "
            f"drift {d['xy_m']:.3f} m {d['yaw_deg']:+.2f}deg over {s['distance_m']:.1f} m  "
            f"arm [{arm}] rad  camera {s['camera']['fps']:.1f} fps "
            f"({s['camera']['frames']} frames, {s['camera']['dropped']} dropped)  "
            f"remote clock {s['remote_offset_ms']:+.3f} ms")


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from youbotloc.sim.world import get_world

    if not args.seconds > 0 or not args.interval > 0 or not args.rate > 0:
        raise UsageError("--seconds, --interval and --rate must be positive")
    snap: Path | None = args.snapshot
    if snap is not None:
        if snap.exists() and not args.force:
            raise UsageError(f"{snap} exists (pass --force to overwrite)")
        if snap.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".ppm"):
            raise UsageError(f"--snapshot {snap}: use a .png or .jpg file name")
        check_output(snap, what="the snapshot")
    cfg = config_from_args(args)
    not_sim = [k for k in ("base", "arm", "camera") if getattr(cfg, k).plugin != "sim"]
    if not_sim:
        raise UsageError(f"'youbotloc sim' runs the simulated robot, but {', '.join(not_sim)} "
                         "use other plugins in this config (set plugin: sim)")
    ctx = DeviceContext.for_config(cfg)
    clock = ctx.clock
    world = get_world(ctx)
    base = registry.create("base", cfg.base, ctx)
    arm = registry.create("arm", cfg.arm, ctx)
    cam = registry.create("camera", cfg.camera, ctx)
    mode = "virtual time" if clock.is_virtual else "real time"
    if not args.json:
        print(f"simulated youBot: route {cfg.sim.route}, seed {cfg.sim.seed}, {mode}, "
              f"camera {cam.intrinsics.width}x{cam.intrinsics.height} "
              f"@ {cam.config.fps:g} fps", flush=True)
    wall0 = time.monotonic()
    frame = None
    with participation(clock):
        with base, arm, cam:
            t0 = clock.now_ns()
            end = t0 + s_to_ns(args.seconds)
            step = s_to_ns(args.interval)
            next_print = t0 + step
            rate = Rate(clock, args.rate)
            while True:
                now = clock.now_ns()
                bs, js = base.read(), arm.read()
                f = cam.latest(0.0, newer_than=frame.seq if frame is not None else -1)
                frame = f or frame
                if now >= next_print or now >= end:
                    s = _state(bs, js, cam, world, (now - t0) / 1e9, time.monotonic() - wall0)
                    print(json.dumps(s) if args.json else _line(s), flush=True)
                    next_print += step
                if now >= end:
                    break
                rate.sleep()
    if snap is not None:
        if frame is None:
            raise DeviceIOError("the simulated camera delivered no frame to snapshot")
        img = frame.image if frame.right is None else np.hstack([frame.image, frame.right])
        snap.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(snap), img):
            raise UsageError(f"could not write {snap}")
        print(f"snapshot: {snap} ({img.shape[1]}x{img.shape[0]}, frame {frame.seq})",
              file=sys.stderr if args.json else sys.stdout)
    return 0
