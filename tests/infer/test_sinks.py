"""Pose sinks: JSON lines, UDP, ROS 2 TF (through the fake rclpy), and never queueing.

The ros2 sink's topics, stamps and QoS are tested against the real rclpy in
``test_ros2_sink.py``; what stays here is TF (``tf2_ros`` is not on PyPI).
"""

from __future__ import annotations

import json
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.fakes import rclpy_pub, waiting
from youbotloc.clock import MonotonicClock
from youbotloc.config import loads_config, parse_mapping
from youbotloc.errors import ConfigError, DeviceIOError, PluginError
from youbotloc.infer.sinks import (
    BackgroundSink,
    JsonLinesSink,
    Ros2Sink,
    UdpSink,
    covariance_6x6,
    pose_record,
)
from youbotloc.registry import DeviceContext, create
from youbotloc.types import Pose2D, PoseEstimate

COV = (0.01, 0.001, 0.0, 0.001, 0.02, 0.0, 0.0, 0.0, 0.003)


def pose(i: int = 0, source: str = "cnn", t_ns: int = 1_000) -> PoseEstimate:
    return PoseEstimate(t_ns, "host_mono", 1.0 + i, -2.0, 0.5, COV, 7_000_000, source, i)


def wait_until(cond: Callable[[], bool]) -> bool:
    return waiting.wait_until(cond, timeout_s=3.0)


def from_record(row: dict[str, Any]) -> PoseEstimate:
    """The pose a JSON record (as parsed) stands for: the covariance list back to a tuple."""
    fields: dict[str, Any] = {k: tuple(v) if k == "covariance" else v for k, v in row.items()}
    return PoseEstimate(**fields)


def test_jsonl_file_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "out" / "poses.jsonl"
    s = JsonLinesSink(JsonLinesSink.Config(path=str(p)))
    s.open()
    sent = [pose(0), pose(1, "fused")]
    def published(n: int) -> Callable[[], bool]:
        return lambda: s.published >= n

    for n, q in enumerate(sent, 1):
        s.publish(q)
        assert wait_until(published(n))
    s.close()
    rows = [json.loads(line) for line in p.read_text().splitlines()]
    assert rows == [pose_record(q) for q in sent]
    back = from_record(rows[1])
    assert back == sent[1]


def test_jsonl_refuses_to_overwrite_unless_appending(tmp_path: Path) -> None:
    p = tmp_path / "poses.jsonl"
    p.write_text("old\n")
    with pytest.raises(DeviceIOError, match="exists"):
        JsonLinesSink(JsonLinesSink.Config(path=str(p), append=False)).open()
    s = JsonLinesSink(JsonLinesSink.Config(path=str(p)))
    s.open()
    s.publish(pose())
    s.close()
    assert p.read_text().splitlines()[0] == "old" and len(p.read_text().splitlines()) == 2


def test_jsonl_stdout(capsys: pytest.CaptureFixture[str]) -> None:
    s = JsonLinesSink(JsonLinesSink.Config())
    s.open()
    s.publish(pose(3))
    s.close()
    assert json.loads(capsys.readouterr().out)["frame_seq"] == 3


def test_source_filter_and_bad_stream() -> None:
    s = JsonLinesSink(JsonLinesSink.Config(sources=("fused",)))
    s.publish(pose(0, "cnn"))
    assert not s._slot
    with pytest.raises(ConfigError, match="unknown stream"):
        JsonLinesSink(JsonLinesSink.Config(sources=("raw",)))


def test_sinks_come_from_the_registry_with_checked_params() -> None:
    cfg = loads_config("sinks:\n  - plugin: udp\n    params: {port: 0}\n", "robot.yaml")
    ctx = DeviceContext(cfg)
    with pytest.raises(ConfigError, match=r"robot.yaml:3: sinks\[0\].params.port: must be >= 1"):
        create("sink", cfg.sinks[0], ctx, ("sinks", 0))
    ok = create("sink", parse_mapping(type(cfg.sinks[0]), {"plugin": "jsonl"}), ctx)
    assert isinstance(ok, JsonLinesSink)


def test_udp_datagrams_on_localhost() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    s = UdpSink(UdpSink.Config(port=rx.getsockname()[1]))
    s.open()
    try:
        s.publish(pose(5))
        got = json.loads(rx.recv(65536))
        assert got == pose_record(pose(5))
    finally:
        s.close()
        rx.close()


def test_udp_without_listener_does_not_fail() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    s = UdpSink(UdpSink.Config(port=port))
    s.open()
    for i in range(5):
        s.publish(pose(i))
        time.sleep(0.01)
    s.close()
    assert s.errors == 0


class SlowSink(BackgroundSink):
    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.written: list[int] = []

    def _write(self, p: PoseEstimate) -> None:
        self.gate.wait(5.0)
        self.written.append(p.frame_seq)


def test_a_slow_sink_drops_old_poses_instead_of_queueing() -> None:
    s = SlowSink()
    s.open()
    s.publish(pose(0))
    assert wait_until(lambda: not s._slot)  # the writer took pose 0 and is stuck on it
    t0 = time.perf_counter()
    for i in range(1, 1001):
        s.publish(pose(i))
    assert time.perf_counter() - t0 < 0.5  # publish never blocks
    s.gate.set()
    s.close()
    assert s.written == [0, 1000]
    assert s.dropped == 999


def test_a_failing_write_is_counted_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    class Broken(BackgroundSink):
        def _write(self, p: PoseEstimate) -> None:
            raise OSError("disk full")
    s = Broken()
    s.open()
    s.publish(pose())
    assert wait_until(lambda: s.errors == 1)
    s.close()
    assert "disk full" in caplog.text


def test_covariance_6x6_places_x_y_yaw() -> None:
    c = covariance_6x6(COV)
    assert len(c) == 36
    assert c[0] == 0.01 and c[1] == 0.001 and c[7] == 0.02 and c[35] == 0.003
    assert c[5] == 0.0 and c[30] == 0.0 and c[14] > 0


# -- ROS 2 --------------------------------------------------------------------------------

def ros_sink(ros_cfg: dict[str, object] | None = None, primary: str = "fused") -> Ros2Sink:
    cfg = parse_mapping(Ros2Sink.Config, ros_cfg or {})
    s = Ros2Sink(cfg, DeviceContext(clock=MonotonicClock()))
    s.primary_source = primary
    return s


def test_ros2_without_rclpy_names_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)  # import fails
    s = ros_sink()
    with pytest.raises(PluginError, match=r"youbotloc\[ros2\].*source /opt/ros"):
        s.open()


def test_ros2_publishes_fused_raw_and_map_odom(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = rclpy_pub.install(monkeypatch)
    clock = MonotonicClock()
    s = ros_sink()
    s.open()
    assert ros.init_calls == 1
    t_capture = clock.now_ns() - 50_000_000  # 50 ms ago
    s.publish(pose(1, "fused", t_capture))
    s.publish(pose(2, "cnn", t_capture))
    s.publish_map_odom(t_capture, Pose2D(0.5, -0.25, math.pi / 2))
    assert wait_until(lambda: len(ros.transforms) == 1 and "youbotloc/pose_raw" in ros.published)
    s.close()
    assert ros.nodes[0].destroyed and ros.shutdown_calls == 1 and not ros.nodes[0].publishers
    fused = ros.published["youbotloc/pose"]
    assert len(fused) == 1
    m = fused[0]
    assert m.header.frame_id == "map"
    assert m.pose.pose.position.x == 2.0 and m.pose.pose.position.y == -2.0
    q = m.pose.pose.orientation
    assert math.isclose(2 * math.atan2(q.z, q.w), 0.5)
    assert m.pose.covariance[0] == 0.01 and m.pose.covariance[35] == 0.003
    # stamped on the ROS clock: its now minus the pose's 50 ms age
    stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    expect = time.time_ns() + ros.ros_offset_ns - 50_000_000
    assert abs(stamp - expect) < 40_000_000
    assert ros.published["youbotloc/pose_raw"][0].pose.pose.position.x == 3.0
    tf = ros.transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "odom")
    assert tf.transform.translation.x == 0.5
    assert math.isclose(2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w),
                        math.pi / 2)


def test_ros2_without_fusion_sends_map_base_link(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = rclpy_pub.install(monkeypatch)
    s = ros_sink({"topic": "/robot/pose", "tf": "map_base_link", "base_frame": "base_footprint"},
                 primary="cnn")
    s.open()
    s.publish(pose(0, "cnn"))
    assert wait_until(lambda: len(ros.transforms) == 1)
    s.close()
    # no raw topic when raw is the primary
    assert sorted(ros.published) == ["/robot/pose", "youbotloc/odometry"]
    assert ros.transforms[0].child_frame_id == "base_footprint"


def test_ros2_tf_none_and_existing_rclpy_context(monkeypatch: pytest.MonkeyPatch) -> None:
    ros = rclpy_pub.install(monkeypatch)
    ros.initialized = True  # the host application already called rclpy.init()
    s = ros_sink({"tf": "none"})
    s.open()
    s.publish(pose(0, "fused"))
    s.publish_map_odom(0, Pose2D(0, 0, 0))
    assert wait_until(lambda: "youbotloc/pose" in ros.published)
    s.close()
    assert ros.transforms == [] and ros.init_calls == 0 and ros.shutdown_calls == 0


def test_ros2_check_available(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)
    reason = Ros2Sink.check_available()
    assert reason is not None and "ROS 2" in reason

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(st.integers(0, 2**63 - 1), finite, finite, finite, st.tuples(*[finite] * 9),
       st.integers(0, 10**12), st.sampled_from(["cnn", "geometric", "fused"]),
       st.integers(-1, 10**9))
def test_json_record_round_trip(t: int, x: float, y: float, yaw: float, cov: tuple[float, ...],
                                lat: int, src: str, seq: int) -> None:
    p = PoseEstimate(t, "host_mono", x, y, yaw, cov, lat, src, seq)
    row = json.loads(json.dumps(pose_record(p), separators=(",", ":")))
    back = from_record(row)
    assert back == p


@pytest.mark.parametrize("bad", [{"x": math.nan}, {"yaw": math.inf},
                                 {"covariance": (math.nan,) + (0.0,) * 8}])
def test_jsonl_never_writes_nan_it_refuses_and_counts(tmp_path: Path, bad: dict[str, Any],
                                                      caplog: pytest.LogCaptureFixture) -> None:
    import dataclasses
    p = tmp_path / "poses.jsonl"
    s = JsonLinesSink(JsonLinesSink.Config(path=str(p)))
    s.synchronous = True
    s.open()
    s.publish(dataclasses.replace(pose(0), **bad))
    s.publish(pose(1, "geometric"))
    s.close()
    lines = p.read_text().splitlines()
    assert len(lines) == 1 and "NaN" not in lines[0] and "Infinity" not in lines[0]
    row = json.loads(lines[0])
    assert row["source"] == "geometric" and row["frame_seq"] == 1
    assert (s.refused, s.published) == (1, 1)
    assert s.describe()["refused"] == 1
    assert "non-finite" in caplog.text


def test_udp_refuses_non_finite_poses() -> None:
    import dataclasses
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    s = UdpSink(UdpSink.Config(port=rx.getsockname()[1]))
    s.synchronous = True
    s.open()
    s.publish(dataclasses.replace(pose(0), y=math.nan))
    s.publish(dataclasses.replace(pose(1, "fused"), fix_source="geometric"))
    s.close()
    row = json.loads(rx.recv(65536))
    rx.close()
    assert row["frame_seq"] == 1 and row["fix_source"] == "geometric"
    assert s.refused == 1


def test_records_carry_path_fields_and_old_readers_keep_working() -> None:
    """The added fields (fix_source, compute_ns) come after the old ones with defaults, so
    records and positional construction from before keep their meaning."""
    p = PoseEstimate(5, "host_mono", 1.0, 2.0, 0.1, COV, 3, "fused", -1, "odometry", 0)
    row = pose_record(p)
    assert list(row)[:9] == ["t_ns", "clock", "x", "y", "yaw", "covariance", "latency_ns",
                             "source", "frame_seq"]
    assert row["fix_source"] == "odometry" and row["compute_ns"] == 0
    old = PoseEstimate(5, "host_mono", 1.0, 2.0, 0.1, COV, 3, "cnn", 7)
    assert pose_record(old)["fix_source"] == "" and pose_record(old)["frame_seq"] == 7
