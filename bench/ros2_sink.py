"""Poses per second through the ros2 sink (the real rclpy) against the jsonl sink, in one run.

    python bench/ros2_sink.py                # 3 s per case
    python bench/ros2_sink.py --seconds 5

Each sink is written synchronously (``synchronous = True``: every ``publish()`` writes the
pose on the caller's thread, none is replaced in the slot), so the rate is the cost of one
pose through the sink's write path:

* **jsonl**: one JSON line per pose to a file (the baseline);
* **ros2, no subscriber**: ``PoseWithCovarianceStamped`` + ``nav_msgs/Odometry`` for each
  fused pose (no TF: tf2_ros is not on PyPI), nobody listening;
* **ros2, one subscriber**: the same with a subscriber node in another process on this run's
  private, localhost-only ROS domain; it reports how many it received.

The runtime publishes a few tens of poses per second (camera and odometry rates): the ratio
tells how much of a core the ROS 2 path costs next to the JSON one.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._timing import rate  # noqa: E402
from tests.ros2_peer import Peer, ros_env  # noqa: E402
from youbotloc.clock import MonotonicClock  # noqa: E402
from youbotloc.config import parse_mapping  # noqa: E402
from youbotloc.infer.sinks import BackgroundSink, JsonLinesSink, Ros2Sink  # noqa: E402
from youbotloc.registry import DeviceContext  # noqa: E402
from youbotloc.types import PoseEstimate  # noqa: E402

COV = (0.01, 0.001, 0.0, 0.001, 0.02, 0.0, 0.0, 0.0, 0.003)


def poses_per_s(sink: BackgroundSink, clock: MonotonicClock, seconds: float) -> float:
    sink.synchronous = True
    sink.primary_source = "fused"
    sink.open()
    n = [0]

    def one() -> None:
        n[0] += 1
        sink.publish(PoseEstimate(clock.now_ns(), clock.name, 0.001 * n[0], -0.5, 0.25, COV,
                                  8_000_000, "fused", -1))
    try:
        return rate(one, seconds)
    finally:
        sink.close()
        if sink.errors:
            raise SystemExit(f"{type(sink).__name__}: {sink.errors} write errors")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    env = ros_env()
    clock = MonotonicClock()
    ctx = DeviceContext(clock=clock)
    ros_cfg = parse_mapping(Ros2Sink.Config, {"topic": "/bench/pose",
                                             "odom_topic": "/bench/odometry", "tf": "none"})
    with tempfile.TemporaryDirectory() as tmp:
        jsonl = poses_per_s(JsonLinesSink(JsonLinesSink.Config(path=f"{tmp}/p.jsonl")), clock,
                            args.seconds)
    alone = poses_per_s(Ros2Sink(ros_cfg, ctx), clock, args.seconds)
    sub = Peer(env, "sub", "/bench/pose:geometry_msgs/PoseWithCovarianceStamped",
               "--count-only", "--seconds", str(4 * args.seconds + 30))
    try:
        sub.wait_for("ready")
        sink = Ros2Sink(ros_cfg, ctx)
        time.sleep(1.0)  # discovery
        watched = poses_per_s(sink, clock, args.seconds)
        published = sink.published
        time.sleep(1.0)
    finally:
        sub.stop()
    counts: dict[str, int] = next((r["counts"] for r in sub.records() if "counts" in r), {})
    got = counts.get("/bench/pose", 0)
    print(f"jsonl sink (file)          {jsonl:10.0f} poses/s")
    print(f"ros2 sink, no subscriber   {alone:10.0f} poses/s   ratio to jsonl {alone / jsonl:.2f}")
    print(f"ros2 sink, 1 subscriber    {watched:10.0f} poses/s   ratio to jsonl "
          f"{watched / jsonl:.2f}   (subscriber got {got} of {published})")
    print(json.dumps({"jsonl_per_s": round(jsonl), "ros2_per_s": round(alone),
                      "ros2_subscribed_per_s": round(watched),
                      "ratio": round(alone / jsonl, 3),
                      "ratio_subscribed": round(watched / jsonl, 3),
                      "subscriber_received": got, "published": published}))


if __name__ == "__main__":
    main()
