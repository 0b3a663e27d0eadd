"""The ros2 sink against the real rclpy: a subscriber node in another process sees every pose.

Expected values come from outside the sink: stamps from the wall clock read when each pose is
made (the sink maps the host clock onto the ROS clock by age, see ``Ros2Sink``), the 6x6
covariance and the quaternions written out by hand. TF is tested with a fake ``tf2_ros``
(not on PyPI) on top of the real rclpy; the fake message classes are checked against the real.
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.fakes import rclpy_pub
from tests.infer.conftest import make_model_file
from tests.ros2_peer import Peer, require_rclpy, ros  # noqa: F401 (fixture)
from youbotloc.cli import main
from youbotloc.clock import MonotonicClock
from youbotloc.config import loads_config, parse_mapping
from youbotloc.infer import doctor
from youbotloc.infer.sinks import TF_OFF, Ros2Sink
from youbotloc.registry import DeviceContext
from youbotloc.types import Pose2D, PoseEstimate

pytestmark = pytest.mark.timeout(120)

#: a 3x3 (x, y, yaw) covariance with nine different entries, so a transposed or shifted
#: layout cannot pass
COV3 = (0.11, 0.12, 0.13, 0.21, 0.22, 0.23, 0.31, 0.32, 0.33)
#: its ROS 6x6 (x, y, z, roll, pitch, yaw) row-major layout, written out by hand
COV6 = [0.0] * 36
for k, v in {0: 0.11, 1: 0.12, 5: 0.13, 6: 0.21, 7: 0.22, 11: 0.23, 30: 0.31, 31: 0.32,
             35: 0.33, 14: 1e-6, 21: 1e-6, 28: 1e-6}.items():
    COV6[k] = v
H = math.sqrt(0.5)
#: yaw -> quaternion (x, y, z, w) about +z, by hand
QUATERNIONS = {0.0: (0.0, 0.0, 0.0, 1.0), math.pi / 2: (0.0, 0.0, H, H),
               -math.pi / 2: (0.0, 0.0, -H, H), math.pi: (0.0, 0.0, 1.0, 0.0),
               math.pi / 3: (0.0, 0.0, 0.5, math.sqrt(3) / 2)}
SUB_TOPICS = ("/yl/pose:geometry_msgs/PoseWithCovarianceStamped",
              "/yl/pose_cnn:geometry_msgs/PoseWithCovarianceStamped",
              "/yl/odometry:nav_msgs/Odometry")


def make_sink(params: dict[str, object], clock: MonotonicClock) -> Ros2Sink:
    cfg = parse_mapping(Ros2Sink.Config, {"topic": "/yl/pose", "raw_topic": "/yl/pose_cnn",
                                          "odom_topic": "/yl/odometry", **params})
    s = Ros2Sink(cfg, DeviceContext(clock=clock))
    s.primary_source = "fused"
    s.synchronous = True  # every pose written on this thread: none replaced in the slot
    return s


def wait_matched(sink: Ros2Sink, n: int = 1, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while min(sink.subscribers().values()) < n:
        assert time.monotonic() < end, f"no subscriber matched: {sink.subscribers()}"
        time.sleep(0.02)


def test_a_subscriber_in_another_process_gets_every_pose(
        ros: dict[str, str], caplog: pytest.LogCaptureFixture,  # noqa: F811
        monkeypatch: pytest.MonkeyPatch) -> None:
    caplog.set_level(logging.INFO, "youbotloc")
    monkeypatch.setitem(sys.modules, "tf2_ros", None)  # as from PyPI: no tf2_ros, so no TF
    clock = MonotonicClock()
    sink = make_sink({"frame_id": "world", "base_frame": "base_footprint", "qos_depth": 1000},
                     clock)
    sub = Peer(ros, "sub", *SUB_TOPICS, "--seconds", "25")
    sent: list[tuple[PoseEstimate, int]] = []  # (pose, expected stamp ns)
    remote: list[tuple[PoseEstimate, int, int]] = []  # (pose, wall before, wall after)
    try:
        sub.wait_for("ready")
        sink.open()
        wait_matched(sink)
        yaws = list(QUATERNIONS)
        for i in range(60):
            age = (i % 7) * 10_000_000  # up to 60 ms old at publication
            mono = clock.now_ns()
            wall = time.time_ns()
            for source in ("fused", "cnn"):
                p = PoseEstimate(mono - age, clock.name, 0.5 * i, -0.25 * i,
                                 yaws[i % len(yaws)], COV3, 8_000_000, source,
                                 -1 if source == "fused" else i)
                sink.publish(p)
                sent.append((p, wall - age))
            time.sleep(0.004)
        for i in range(5):  # a pose on another clock is stamped ros_now - latency_ns
            p = PoseEstimate(123, "remote", 100.0 + i, 0.0, 0.0, COV3, 30_000_000, "fused", -1)
            before = time.time_ns()
            sink.publish(p)
            remote.append((p, before, time.time_ns()))
        time.sleep(1.0)
        assert sink.describe()["published"] == 125 and sink.describe()["tf"] is False
    finally:
        sink.close()
        sub.stop()
    rows = sub.records()
    by_topic: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_topic.setdefault(str(r["topic"]), []).append(r)
    fused = [(p, st) for p, st in sent if p.source == "fused"]
    cnn = [(p, st) for p, st in sent if p.source == "cnn"]
    assert len(by_topic["/yl/pose"]) == len(fused) + len(remote)  # every pose, none doubled
    assert len(by_topic["/yl/odometry"]) == len(fused) + len(remote)
    assert len(by_topic["/yl/pose_cnn"]) == len(cnn)
    for topic, expect in (("/yl/pose", fused), ("/yl/odometry", fused), ("/yl/pose_cnn", cnn)):
        for (p, stamp), r in zip(expect, by_topic[topic]):
            assert r["frame_id"] == "world"
            assert (r["x"], r["y"], r["z"]) == (p.x, p.y, 0.0)
            assert r["q"] == pytest.approx(QUATERNIONS[p.yaw], abs=1e-12)
            assert r["cov"] == COV6
            assert abs(int(r["stamp_ns"]) - stamp) < 10_000_000, (topic, p, r)
            if topic == "/yl/odometry":
                assert r["child_frame_id"] == "base_footprint" and r["twist"] == [0, 0, 0]
    for (p, before, after), r in zip(remote, by_topic["/yl/pose"][len(fused):]):
        assert r["x"] == p.x
        assert before - 30_000_000 <= int(r["stamp_ns"]) <= after - 30_000_000
    tf_off = [r for r in caplog.records if "TF is off" in r.getMessage()]
    assert len(tf_off) == 1 and "tf2_ros" in tf_off[0].getMessage()


def test_map_fixes_have_their_own_topic_and_non_finite_poses_are_refused(
        ros: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: F811
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    clock = MonotonicClock()
    sink = make_sink({"geometric_topic": "/yl/pose_map", "qos_depth": 100}, clock)
    sub = Peer(ros, "sub", *SUB_TOPICS, "/yl/pose_map:geometry_msgs/PoseWithCovarianceStamped",
               "--seconds", "20")
    try:
        sub.wait_for("ready")
        sink.open()
        wait_matched(sink)
        for i in range(5):
            now = clock.now_ns()
            sink.publish(PoseEstimate(now, clock.name, 1.0 + i, 2.0, 0.0, COV3, 0,
                                      "geometric", i))
            sink.publish(PoseEstimate(now, clock.name, float("nan"), 2.0, 0.0, COV3, 0,
                                      "geometric", 100 + i))
            sink.publish(PoseEstimate(now, clock.name, 9.0, 9.0, 0.0, COV3, 0, "cnn", i))
        time.sleep(1.0)
        assert sink.refused == 5
    finally:
        sink.close()
        sub.stop()
    got: dict[str, list[float]] = {}
    for r in sub.records():
        got.setdefault(str(r["topic"]), []).append(float(r["x"]))
    assert got["/yl/pose_map"] == [1.0, 2.0, 3.0, 4.0, 5.0]  # every fix, no NaN one
    assert got["/yl/pose_cnn"] == [9.0] * 5  # map fixes never mixed into the raw CNN topic
    assert "/yl/pose" not in got


def test_qos_mismatch_with_a_subscriber_is_said(ros: dict[str, str],  # noqa: F811
                                                caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, "youbotloc")
    sink = make_sink({"qos": "best_effort", "odom_topic": "", "raw_topic": ""}, MonotonicClock())
    sub = Peer(ros, "sub", SUB_TOPICS[0], "--seconds", "15")  # a reliable subscription
    try:
        sub.wait_for("ready")
        sink.open()
        end = time.monotonic() + 15
        while sink.describe()["incompatible_qos"] < 1:
            assert time.monotonic() < end, "no incompatible-QoS event"
            time.sleep(0.05)
        assert sink.subscribers() == {"/yl/pose": 0}
    finally:
        sink.close()
        sub.stop()
    said = [r.getMessage() for r in caplog.records if "requests QoS" in r.getMessage()]
    assert said == ["ros2 sink: a subscriber of /yl/pose requests QoS this best_effort "
                    "publisher does not offer (RELIABILITY); it receives nothing: it requests "
                    "reliable, set qos: reliable here or best-effort there"]


def test_tf_goes_out_whenever_tf2_ros_imports(ros: dict[str, str],  # noqa: F811
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    sent = rclpy_pub.install_tf2_ros(monkeypatch)  # the real rclpy, a recording tf2_ros
    clock = MonotonicClock()
    sink = make_sink({"tf": "map_odom"}, clock)
    sink.open()
    try:
        sink.publish_map_odom(clock.now_ns(), Pose2D(0.5, -0.25, math.pi / 2))
        sink.primary_source = "cnn"  # without fusion map_odom falls back to map -> base_link
        sink.publish(PoseEstimate(clock.now_ns(), clock.name, 1.0, 2.0, math.pi / 3, COV3, 0,
                                  "cnn", 0))
    finally:
        sink.close()
    assert [(t.header.frame_id, t.child_frame_id) for t in sent] == [("map", "odom"),
                                                                    ("map", "base_link")]
    assert type(sent[0]).__module__.startswith("geometry_msgs")  # real messages
    r = sent[0].transform
    assert (r.translation.x, r.translation.y) == (0.5, -0.25)
    assert (r.rotation.z, r.rotation.w) == pytest.approx((H, H))
    assert (sent[1].transform.rotation.z, sent[1].transform.rotation.w) == pytest.approx(
        (0.5, math.sqrt(3) / 2))


def test_doctor_says_tf_is_off_without_tf2_ros(monkeypatch: pytest.MonkeyPatch) -> None:
    rclpy_pub.install(monkeypatch)
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    cfg = loads_config("sinks:\n  - {plugin: ros2}\n  - {plugin: ros2, params: {tf: none}}\n",
                       "robot.yaml")
    # the sink is available (rclpy is); the TF warning is the plugin's own doctor hook
    assert [(x.status, x.detail) for x in doctor.sink_checks(cfg)] == [("ok", ""), ("ok", "")]
    c = [*Ros2Sink.doctor_checks("sinks[0]", cfg.sinks[0], cfg),
         *Ros2Sink.doctor_checks("sinks[1]", cfg.sinks[1], cfg)]
    assert [(x.status, x.detail) for x in c] == [("warn", TF_OFF)]


def test_waiting_for_subscribers_gives_up_with_a_warning(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    rclpy_pub.install(monkeypatch)  # nobody ever subscribes there
    sink = make_sink({"wait_subscribers_s": 0.2, "raw_topic": ""}, MonotonicClock())
    t0 = time.monotonic()
    sink.open()
    waited = time.monotonic() - t0
    sink.close()
    assert waited >= 0.2
    assert "ros2 sink: no subscriber on /yl/pose, /yl/odometry after 0.2 s; publishing " \
        "anyway" in caplog.text


def test_fake_messages_have_the_real_fields() -> None:
    require_rclpy()
    import importlib
    for cls in rclpy_pub.MESSAGES:
        pkg, name = cls.ros_type.split("/")
        real = getattr(importlib.import_module(f"{pkg}.msg"), name)
        assert rclpy_pub.ros_field_types(cls) == real.get_fields_and_field_types(), name


def test_fake_api_matches_the_real_signatures(monkeypatch: pytest.MonkeyPatch) -> None:
    require_rclpy()
    import importlib

    def resolve(dotted: str) -> Callable[..., object]:
        parts = dotted.split(".")
        for i in range(len(parts), 0, -1):
            try:
                obj: object = importlib.import_module(".".join(parts[:i]))
            except ImportError:
                continue
            for attr in parts[i:]:
                obj = getattr(obj, attr)
            assert callable(obj), dotted
            return obj
        raise ImportError(dotted)

    real: dict[str, inspect.Signature] = {}
    for dotted in rclpy_pub.API:
        if dotted.startswith("tf2_ros"):
            continue  # not installable here
        real[dotted] = inspect.signature(resolve(dotted))
    rclpy_pub.install(monkeypatch)
    for dotted, real_sig in real.items():
        fake = inspect.signature(resolve(dotted))
        for name, param in fake.parameters.items():
            assert name in real_sig.parameters, f"{dotted}: the real one has no {name!r}"
            assert param.kind == real_sig.parameters[name].kind, f"{dotted}({name})"


VIEWING = (2.9496, 0.65, -1.85, 3.25, 2.9234)


def test_run_on_the_simulated_robot_seen_from_a_subscriber(
        ros: dict[str, str], tmp_path: Path) -> None:  # noqa: F811
    model = make_model_file(tmp_path / "sim.pt", width=336, height=188, input_size=(168, 94),
                            arm_pose=VIEWING)
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(f"""
camera:
  plugin: sim
  params: {{fps: 30, scale: 0.5}}
sinks:
  - plugin: jsonl
    params: {{path: {tmp_path / 'poses.jsonl'}}}
  - plugin: ros2
    params: {{topic: /yl/pose, raw_topic: /yl/pose_cnn, odom_topic: /yl/odometry,
              qos_depth: 1000, wait_subscribers_s: 20}}
runtime:
  fusion: {{odom_rate_hz: 20}}
""")
    sub = Peer(ros, "sub", *SUB_TOPICS, "--seconds", "60")
    try:
        sub.wait_for("ready")
        rc = main(["-c", str(cfg), "run", "--model", str(model), "--seconds", "4",
                   "--summary", str(tmp_path / "summary.json")])
        assert rc == 0
        time.sleep(1.0)
    finally:
        sub.stop()
    rows = sub.records()
    summary = json.loads((tmp_path / "summary.json").read_text())
    jsonl = [json.loads(x) for x in (tmp_path / "poses.jsonl").read_text().splitlines()]
    for topic, source in (("/yl/pose", "fused"), ("/yl/pose_cnn", "cnn"),
                          ("/yl/odometry", "fused")):
        want = [(r["x"], r["y"]) for r in jsonl if r["source"] == source]
        got = [(r["x"], r["y"]) for r in rows if r["topic"] == topic]
        assert got == want, topic  # every pose (the sink waited for discovery), in order
    assert summary["fused"] == len([r for r in jsonl if r["source"] == "fused"])
