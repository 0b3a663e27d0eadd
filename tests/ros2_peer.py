"""The real rclpy for tests: a test-run's private ROS graph and a peer node in another process.

:func:`require_rclpy` skips a test only where rclpy cannot be imported because it is not
installed (the ``ros2`` extra has wheels for Linux x86-64 only); where it is installed but
fails to import, the test fails, since that is a broken set-up, not a missing one. Under
``YOUBOTLOC_REQUIRE_TOOLS=1`` (CI) on Linux x86-64 a missing rclpy fails too.

:func:`ros_env` gives every test run its own ``ROS_DOMAIN_ID`` (from the pid) and
localhost-only discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, Jazzy), in this process
and in every peer it starts, so the tests never send DDS traffic off this machine and two
runs side by side do not see each other.

The peer (``python -m tests.ros2_peer sub|pub ...``) is a plain rclpy node:

* ``sub TOPIC:TYPE ...`` prints ``ready`` and then one JSON object per received message
  (:func:`msg_record`) on stdout (``--count-only``: only the counts per topic, at the end);
* ``pub`` publishes ``/odom`` (``nav_msgs/Odometry``) and ``/joint_states`` (wheels, then the
  arm) for message ``i`` = 0..count-1 with the values of :func:`odom_values`, skipping
  ``--skip`` indices (lost messages) and pausing ``--pause-s`` after ``--pause-after``.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import json
import math
import os
import platform
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

#: the header stamp of the publisher peer's message 0 (ns)
T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 10_000_000
WHEEL_JOINTS = ["wheel_joint_fl", "wheel_joint_fr", "wheel_joint_bl", "wheel_joint_br"]
#: what the youBot wrapper publishes for the wheels (LF and LB negated)
WHEELS_WIRE = [-1.0, 2.0, -3.0, 4.0]
ARM_JOINTS = ["arm_joint_1", "arm_joint_2", "arm_joint_3", "arm_joint_4", "arm_joint_5"]
DOMAIN_ID = 20 + os.getpid() % 200


def wheels_expected_here() -> bool:
    """Whether the ``ros2`` extra has wheels for this machine (so CI must have rclpy)."""
    return sys.platform == "linux" and platform.machine() == "x86_64"


def require_rclpy() -> None:
    """Skip without rclpy; fail where it is installed but broken, or must be there (CI)."""
    if importlib.util.find_spec("rclpy") is None:
        if os.environ.get("YOUBOTLOC_REQUIRE_TOOLS") == "1" and wheels_expected_here():
            pytest.fail("rclpy is required here (YOUBOTLOC_REQUIRE_TOOLS=1, Linux x86-64): "
                        "pip install '.[ros2]'")
        pytest.skip("rclpy is not installed (pip install 'youbotloc[ros2]' on Linux x86-64, "
                    "or source a ROS 2 install)")
    try:
        importlib.import_module("rclpy")
    except ImportError as err:
        pytest.fail(f"rclpy is installed but does not import: {err}")


def ros_env() -> dict[str, str]:
    """Set this run's domain and localhost-only discovery; the environment for peers."""
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for var in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
        os.environ.pop(var, None)
    return dict(os.environ)


@pytest.fixture
def ros() -> Iterator[dict[str, str]]:
    """Real rclpy on this run's private domain; yields the environment for peers."""
    require_rclpy()
    yield ros_env()


class Peer:
    """A peer process (``python -m tests.ros2_peer ...``) whose stdout a thread keeps reading
    (so a chatty peer never blocks on a full pipe)."""

    def __init__(self, env: dict[str, str], *args: str) -> None:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(env, PYTHONPATH=root + os.pathsep + env.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.ros2_peer", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env, cwd=root)
        self.lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)
        self.lines.put("")  # end of output

    def readline(self, timeout_s: float = 20.0) -> str:
        """The next stdout line ("" at the end); fails after ``timeout_s``."""
        try:
            return self.lines.get(timeout=timeout_s)
        except queue.Empty:
            self.stop()
            raise AssertionError(f"peer said nothing for {timeout_s} s: "
                                 f"{self.stderr()}") from None

    def wait_for(self, word: str, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            line = self.readline(max(0.1, end - time.monotonic()))
            if line.strip() == word:
                return
            if not line:
                break
        raise AssertionError(f"peer never said {word!r}: {self.stderr()}")

    def records(self, timeout_s: float = 20.0) -> list[dict[str, Any]]:
        """Every JSON line until the peer's output ends."""
        out = []
        end = time.monotonic() + timeout_s
        while True:
            line = self.readline(max(0.1, end - time.monotonic()))
            if not line:
                break
            if line.startswith("{"):
                out.append(json.loads(line))
        self.proc.wait(5)
        return out

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()[-2000:]

    def stop(self) -> None:
        """End the peer (SIGINT first: rclpy shuts down cleanly on it)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


# -- what the publisher peer sends ------------------------------------------------------------

def odom_values(i: int) -> dict[str, Any]:
    """Message ``i`` of the publisher peer: stamp, pose, twist and arm joints."""
    yaw = math.remainder(0.05 * i, 2 * math.pi)
    return {"t_ns": T0_NS + i * PERIOD_NS, "x": 0.01 * i, "y": -0.02 * i, "yaw": yaw,
            "vx": 0.1, "vy": -0.05, "wz": 0.2,
            "arm": [0.1 + 0.001 * i, 0.2, -0.3, 0.4, 0.5]}


def _stamp(msg: Any, t_ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)


def _qos(name: str, depth: int) -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    rel = ReliabilityPolicy.RELIABLE if name == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=rel)


def msg_record(topic: str, msg: Any) -> dict[str, Any]:
    """A received pose, odometry or transform message as JSON."""
    rec: dict[str, Any] = {"topic": topic, "frame_id": msg.header.frame_id,
                           "stamp_ns": msg.header.stamp.sec * 1_000_000_000
                           + msg.header.stamp.nanosec}
    pose = msg.pose.pose
    o = pose.orientation
    rec.update(x=pose.position.x, y=pose.position.y, z=pose.position.z,
               q=[o.x, o.y, o.z, o.w], cov=list(msg.pose.covariance))
    if hasattr(msg, "child_frame_id"):
        rec["child_frame_id"] = msg.child_frame_id
        tw = msg.twist.twist
        rec["twist"] = [tw.linear.x, tw.linear.y, tw.angular.z]
    return rec


def _sub(args: argparse.Namespace) -> None:
    import rclpy
    rclpy.init()
    node = rclpy.create_node("youbotloc_test_sub")
    counts: dict[str, int] = {}

    def on_msg(topic: str, msg: Any) -> None:
        counts[topic] = counts.get(topic, 0) + 1
        if not args.count_only:
            print(json.dumps(msg_record(topic, msg)), flush=True)

    for spec in args.topics:
        topic, _, type_name = spec.partition(":")
        pkg, _, name = type_name.partition("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        node.create_subscription(cls, topic, functools.partial(on_msg, topic),
                                 _qos(args.qos, 1000))
    print("ready", flush=True)
    end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < end and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if args.count_only:
            print(json.dumps({"counts": counts}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _pub(args: argparse.Namespace) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node("youbotloc_test_pub")
    qos = _qos(args.qos, 1000)
    odom_pub = node.create_publisher(Odometry, "/odom", qos)
    js_pub = node.create_publisher(JointState, "/joint_states", qos)
    print("ready", flush=True)
    if args.wait_subscribers:
        pubs = {"odom": odom_pub, "joint_states": js_pub}
        wait = [pubs[t] for t in args.wait_subscribers.split(",")]
        end = time.monotonic() + 20
        while time.monotonic() < end and min(p.get_subscription_count() for p in wait) < 1:
            time.sleep(0.02)
        matched = min(p.get_subscription_count() for p in wait) >= 1
        print("matched" if matched else "unmatched", flush=True)
    skip = {int(s) for s in args.skip.split(",") if s}
    for i in range(args.count):
        v = odom_values(i)
        if i not in skip:
            js = JointState()
            _stamp(js, v["t_ns"])
            js.name, js.position, js.velocity = WHEEL_JOINTS, WHEELS_WIRE, [0.5, 0.5, 0.5, 0.5]
            js_pub.publish(js)
            arm = JointState()
            _stamp(arm, v["t_ns"])
            arm.name, arm.position = ARM_JOINTS + ["gripper_finger_joint_l"], v["arm"] + [0.01]
            js_pub.publish(arm)
            m = Odometry()
            _stamp(m, v["t_ns"])
            m.header.frame_id, m.child_frame_id = "odom", "base_footprint"
            p = m.pose.pose
            p.position.x, p.position.y = v["x"], v["y"]
            p.orientation.z, p.orientation.w = math.sin(v["yaw"] / 2), math.cos(v["yaw"] / 2)
            tw = m.twist.twist
            tw.linear.x, tw.linear.y, tw.angular.z = v["vx"], v["vy"], v["wz"]
            odom_pub.publish(m)
        time.sleep(1.0 / args.rate)
        if i == args.pause_after:
            time.sleep(args.pause_s)
    time.sleep(args.linger_s)
    print("done", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m tests.ros2_peer")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sub")
    s.add_argument("topics", nargs="+", help="TOPIC:pkg/Type")
    s.add_argument("--seconds", type=float, default=10.0)
    s.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable")
    s.add_argument("--count-only", action="store_true",
                   help="print only {\"counts\": {topic: n}} when stopped")
    p = sub.add_parser("pub")
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable")
    p.add_argument("--wait-subscribers", default="", metavar="odom,joint_states",
                   help="wait until these topics have a subscriber before publishing")
    p.add_argument("--skip", default="", help="comma-separated indices not published")
    p.add_argument("--pause-after", type=int, default=-1)
    p.add_argument("--pause-s", type=float, default=0.0)
    p.add_argument("--linger-s", type=float, default=0.5)
    args = ap.parse_args(argv)
    try:
        (_sub if args.cmd == "sub" else _pub)(args)
    except BaseException:
        import rclpy
        if rclpy.ok():
            raise
        # stopped with SIGINT (Peer.stop): rclpy shut the context down under us




if __name__ == "__main__":
    main()
