"""Bag export read back by independent readers; ROS 1 / ROS 2 bag import."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np
import pytest

from tests.fakes.record_world import FakeWorld, record_fake
from youbotloc.errors import SessionError
from youbotloc.record.bag import import_bag, list_topics
from youbotloc.record.bag_export import export_session
from youbotloc.record.session import Session

if TYPE_CHECKING:
    from rosbags.typesys.store import MsgType


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_fake(tmp_path_factory.mktemp("bag") / "s", 2.0, world=FakeWorld())


def _read_with_plain_mcap(path: Path) -> dict[str, list[tuple[int, str, object]]]:
    """The plain ``mcap`` reader for the container, rosbags only for CDR decoding."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list[tuple[int, str, object]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            msg = ts.deserialize_cdr(message.data, schema.name)
            out.setdefault(channel.topic, []).append((message.log_time, schema.name, msg))
    return out


def test_export_is_readable_by_the_plain_mcap_reader(session: Path, tmp_path: Path) -> None:
    from rosbags.typesys.stores.ros2_humble import nav_msgs__msg__Odometry as Odometry
    from rosbags.typesys.stores.ros2_humble import (
        sensor_msgs__msg__CompressedImage as CompressedImage,
    )
    from rosbags.typesys.stores.ros2_humble import sensor_msgs__msg__JointState as JointState
    s = Session.open(session)
    summary = export_session(session, tmp_path / "s.mcap")
    assert summary.messages == {"image": 61, "odom": 201, "joints": 21, "gt": 201}
    msgs = _read_with_plain_mcap(tmp_path / "s.mcap")
    imgs = msgs["/camera/image/compressed"]
    assert len(imgs) == 61
    t, typ, m = imgs[5]
    assert typ == "sensor_msgs/msg/CompressedImage" and isinstance(m, CompressedImage)
    assert m.format == "jpeg"
    assert t == s.frames["t_ns"][5]
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t
    assert bytes(m.data) == s.frame_path(5).read_bytes()
    odom = msgs["/odom"]
    t, typ, m = odom[100]
    assert typ == "nav_msgs/msg/Odometry" and isinstance(m, Odometry)
    # odometry is stamped at the corrected local time, not the youBot PC's clock
    assert abs(t - s.base["t_read_ns"][100]) < 100_000
    assert m.pose.pose.position.x == pytest.approx(s.base["x"][100])
    q = m.pose.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(s.base["yaw"][100], abs=1e-9)
    js = msgs["/joint_states"][0][2]
    assert isinstance(js, JointState)
    assert list(js.name)[0] == "arm_joint_1"
    assert js.position[0] == pytest.approx(s.joints["q1"][0])
    assert len(msgs["/ground_truth"]) == 201
    times = [t for topic in msgs.values() for t, _, _ in topic]
    assert min(times) >= s.frames["t_ns"][0] - 10**9


class _ImageFields(Protocol):
    """The ``sensor_msgs/msg/Image`` fields read here (rosbags' deserialize gives ``object``)."""

    width: int
    height: int
    encoding: str


def test_export_folder_is_a_rosbag2_bag(session: Path, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    export_session(session, tmp_path / "bagdir", raw=True)
    assert (tmp_path / "bagdir" / "metadata.yaml").is_file()
    with AnyReader([tmp_path / "bagdir"]) as r:
        conns = [c for c in r.connections if c.topic == "/camera/image"]
        assert conns[0].msgtype == "sensor_msgs/msg/Image"
        _, _, raw = next(r.messages(connections=conns))
        # AnyReader builds its message classes from the bag's own definitions
        img = cast(_ImageFields, r.deserialize(raw, conns[0].msgtype))
        assert (img.width, img.height, img.encoding) == (64, 48, "bgr8")


def test_export_refuses_to_overwrite(session: Path, tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"")
    with pytest.raises(SessionError, match="already exists"):
        export_session(session, tmp_path / "x.mcap")


def test_round_trip_export_import(session: Path, tmp_path: Path) -> None:
    export_session(session, tmp_path / "s.mcap")
    topics = {t for t, _, _ in list_topics(tmp_path / "s.mcap")}
    assert {"/odom", "/ground_truth", "/camera/image/compressed"} <= topics
    res = import_bag(tmp_path / "s.mcap", tmp_path / "imp", image_topic="/camera/image/compressed",
                     odom_topic="/odom", label_topic="/ground_truth", arm_q=(0.0,) * 5)
    assert (res.frames, res.odometry, res.labels) == (61, 201, 201)
    a, b = Session.open(session), Session.open(tmp_path / "imp")
    assert b.finished and set(b.frames["clock"]) == {"bag"}
    np.testing.assert_array_equal(a.frames["t_ns"], b.frames["t_ns"])
    assert a.ground_truth is not None and b.ground_truth is not None
    np.testing.assert_allclose(a.ground_truth["x"], b.ground_truth["x"], atol=1e-8)
    assert b.frame_path(3).read_bytes() == a.frame_path(3).read_bytes()
    assert b.arm_pose == (0.0,) * 5
    with pytest.raises(SessionError, match="refusing to overwrite"):
        import_bag(tmp_path / "s.mcap", tmp_path / "imp", image_topic="/camera/image/compressed",
                   odom_topic="/odom")


def _ros1_bag(path: Path, n: int = 20) -> int:
    """A thesis-style ROS 1 bag: raw rgb8 images at 10 Hz, odometry at 50 Hz, ZED odometry."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    t0 = 1_600_000_000 * 10**9

    def header(t: int, frame: str = "") -> MsgType:
        return T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](
            sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)

    def odom(t: int, x: float, yaw: float) -> MsgType:
        P = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                          w=math.cos(yaw / 2)))
        z = np.zeros(36)
        V = T["geometry_msgs/msg/Vector3"]
        return T["nav_msgs/msg/Odometry"](
            header=header(t, "odom"), child_frame_id="base",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=P, covariance=z),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.1, y=0.0, z=0.0),
                                                   angular=V(x=0.0, y=0.0, z=0.0)),
                covariance=z))
    with Writer(path) as w:
        ci = w.add_connection("/zed/left/image_rect_color", "sensor_msgs/msg/Image",
                              typestore=ts)
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cz = w.add_connection("/zed/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for k in range(n * 5):
            t = t0 + k * 20_000_000
            w.write(co, t, ts.serialize_ros1(odom(t, 0.002 * k, 0.0), "nav_msgs/msg/Odometry"))
            w.write(cz, t, ts.serialize_ros1(odom(t, 0.0021 * k, 0.01),
                                             "nav_msgs/msg/Odometry"))
            if k % 5 == 0:
                img = np.zeros((12, 16, 3), np.uint8)
                img[..., 0] = 255  # red in rgb8
                msg = T["sensor_msgs/msg/Image"](header=header(t, "cam"), height=12, width=16,
                                                 encoding="rgb8", is_bigendian=0, step=48,
                                                 data=img.reshape(-1))
                w.write(ci, t, ts.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    return t0


def test_import_ros1_bag_and_build(tmp_path: Path) -> None:
    import cv2

    from youbotloc.dataset.build import build_dataset
    t0 = _ros1_bag(tmp_path / "thesis.bag")
    res = import_bag(tmp_path / "thesis.bag", tmp_path / "s", odom_topic="/odom",
                     image_topic="/zed/left/image_rect_color", label_topic="/zed/odom",
                     arm_q=(2.9496, 0.65, -1.85, 3.25, 2.9234))
    assert (res.frames, res.odometry, res.labels) == (20, 100, 100)
    s = Session.open(tmp_path / "s")
    assert s.frames["t_ns"][0] == t0
    img = cv2.imread(str(s.frame_path(0)))
    assert img is not None
    assert img.shape == (12, 16, 3) and img[5, 5, 2] > 200  # red arrives as BGR red
    assert s.camera["width"] == 16
    summ = build_dataset([tmp_path / "s"], tmp_path / "ds", label_source="ground_truth",
                         to_camera=False)
    assert summ.kept == 20 and summ.rejected["label_gap"] == 0
    summ = build_dataset([tmp_path / "s"], tmp_path / "ds2", label_source="odometry")
    assert summ.label_frame == "camera"


def test_import_missing_topic_lists_the_topics(tmp_path: Path) -> None:
    _ros1_bag(tmp_path / "b.bag", n=2)
    with pytest.raises(SessionError, match=r"no topic /nope .*topics: /odom"):
        import_bag(tmp_path / "b.bag", tmp_path / "s", image_topic="/nope", odom_topic="/odom")


def test_truncated_mcap_is_a_clear_error(session: Path, tmp_path: Path) -> None:
    export_session(session, tmp_path / "s.mcap")
    data = (tmp_path / "s.mcap").read_bytes()
    (tmp_path / "t.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(SessionError, match="t.mcap"):
        list_topics(tmp_path / "t.mcap")
