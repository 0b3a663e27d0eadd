"""A fake ROS 2 Python client for what the real one cannot do here: TF.

``tf2_ros`` is not on PyPI, so the sink's TF output is tested against this fake (rclpy, the
message packages the ros2 sink uses, and ``tf2_ros``); everything else is tested against the
real rclpy (``tests/ros2_peer.py``). It records what is published instead of talking DDS.
Install it for one test with ``ros = install(monkeypatch)``; then
``ros.published["youbotloc/pose"]`` is the list of messages sent on that topic and
``ros.transforms`` the TF transforms. Messages check their field types the way the generated
Python classes do (assigning a str to a float field raises), and
``tests/infer/test_ros2_sink_real.py`` checks their fields against the real classes
(:data:`MESSAGES`), and the fake modules' functions against the real signatures.
"""

from __future__ import annotations

import enum
import importlib.machinery
import sys
import threading
import time
import types
from dataclasses import dataclass, field
from typing import Any


class _Msg:
    """Base of the fake messages: only declared slots, typed like rosidl's Python classes."""

    _types: dict[str, Any] = {}
    #: the real message type, ``package/Name``
    ros_type = ""

    def __init_subclass__(cls, **kw: Any) -> None:
        """Each message declares its fields twice: annotated for mypy, in ``_types`` for the
        checks at run time. The two lists must name the same fields."""
        super().__init_subclass__(**kw)
        declared = set(cls.__dict__.get("__annotations__", {}))
        if "_types" in cls.__dict__ and declared != set(cls._types):
            raise TypeError(f"{cls.__name__}: annotated fields {sorted(declared)} are not "
                            f"the _types fields {sorted(cls._types)}")

    def __init__(self, **kw: Any) -> None:
        for name, tp in self._types.items():
            object.__setattr__(self, name, tp() if isinstance(tp, type) else tp[1]())
        for k, v in kw.items():
            setattr(self, k, v)

    def __setattr__(self, name: str, value: Any) -> None:
        if name not in self._types:
            raise AttributeError(f"{type(self).__name__} has no field {name!r}")
        tp = self._types[name]
        if tp is float:
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise AssertionError(f"{name} must be float, got {value!r}")
            value = float(value)
        elif tp is int:
            if not isinstance(value, int) or isinstance(value, bool):
                raise AssertionError(f"{name} must be int, got {value!r}")
        elif tp is str:
            if not isinstance(value, str):
                raise AssertionError(f"{name} must be str, got {value!r}")
        elif isinstance(tp, tuple) and tp[0] == "array36":
            value = [float(v) for v in value]
            if len(value) != 36:
                raise AssertionError(f"{name} needs 36 values, got {len(value)}")
        elif isinstance(tp, type) and not isinstance(value, tp):
            raise AssertionError(f"{name} must be {tp.__name__}, got {type(value).__name__}")
        object.__setattr__(self, name, value)


class Time(_Msg):
    ros_type = "builtin_interfaces/Time"
    sec: int
    nanosec: int
    _types = {"sec": int, "nanosec": int}

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "nanosec" and not 0 <= value < 1_000_000_000:
            raise AssertionError(f"nanosec out of range: {value}")
        super().__setattr__(name, value)


class Header(_Msg):
    ros_type = "std_msgs/Header"
    stamp: Time
    frame_id: str
    _types = {"stamp": Time, "frame_id": str}


class Point(_Msg):
    ros_type = "geometry_msgs/Point"
    x: float
    y: float
    z: float
    _types = {"x": float, "y": float, "z": float}


class Vector3(_Msg):
    ros_type = "geometry_msgs/Vector3"
    x: float
    y: float
    z: float
    _types = {"x": float, "y": float, "z": float}


class Quaternion(_Msg):
    ros_type = "geometry_msgs/Quaternion"
    x: float
    y: float
    z: float
    w: float
    _types = {"x": float, "y": float, "z": float, "w": float}

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        if "w" not in kw:
            self.w = 1.0


class Pose(_Msg):
    ros_type = "geometry_msgs/Pose"
    position: Point
    orientation: Quaternion
    _types = {"position": Point, "orientation": Quaternion}


class PoseWithCovariance(_Msg):
    ros_type = "geometry_msgs/PoseWithCovariance"
    pose: Pose
    covariance: list[float]
    _types = {"pose": Pose, "covariance": ("array36", lambda: [0.0] * 36)}


class PoseWithCovarianceStamped(_Msg):
    ros_type = "geometry_msgs/PoseWithCovarianceStamped"
    header: Header
    pose: PoseWithCovariance
    _types = {"header": Header, "pose": PoseWithCovariance}


class Transform(_Msg):
    ros_type = "geometry_msgs/Transform"
    translation: Vector3
    rotation: Quaternion
    _types = {"translation": Vector3, "rotation": Quaternion}


class TransformStamped(_Msg):
    ros_type = "geometry_msgs/TransformStamped"
    header: Header
    child_frame_id: str
    transform: Transform
    _types = {"header": Header, "child_frame_id": str, "transform": Transform}


class Twist(_Msg):
    ros_type = "geometry_msgs/Twist"
    linear: Vector3
    angular: Vector3
    _types = {"linear": Vector3, "angular": Vector3}


class TwistWithCovariance(_Msg):
    ros_type = "geometry_msgs/TwistWithCovariance"
    twist: Twist
    covariance: list[float]
    _types = {"twist": Twist, "covariance": ("array36", lambda: [0.0] * 36)}


class Odometry(_Msg):
    ros_type = "nav_msgs/Odometry"
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance
    _types = {"header": Header, "child_frame_id": str, "pose": PoseWithCovariance,
              "twist": TwistWithCovariance}


#: every fake message class, checked field by field against the real ones
MESSAGES = (Time, Header, Point, Vector3, Quaternion, Pose, PoseWithCovariance,
            PoseWithCovarianceStamped, Transform, TransformStamped, Twist, TwistWithCovariance,
            Odometry)


def ros_field_types(cls: type[_Msg]) -> dict[str, str]:
    """The fake's fields as rosidl spells them (``get_fields_and_field_types()``)."""
    names = {float: "double", str: "string"}
    out = {}
    for name, tp in cls._types.items():
        if isinstance(tp, tuple):
            out[name] = "double[36]"
        elif isinstance(tp, type) and issubclass(tp, _Msg):
            out[name] = tp.ros_type
        elif tp is int:  # only builtin_interfaces/Time has ints
            out[name] = "int32" if name == "sec" else "uint32"
        else:
            out[name] = names[tp]
    return out


@dataclass
class FakeRos:
    """What the fake middleware saw."""

    published: dict[str, list[Any]] = field(default_factory=dict)
    transforms: list[TransformStamped] = field(default_factory=list)
    nodes: list[Any] = field(default_factory=list)
    initialized: bool = False
    init_calls: int = 0
    shutdown_calls: int = 0
    #: ROS clock = host realtime + this offset (ns), so tests can tell the clocks apart
    ros_offset_ns: int = 1_000_000_000_000
    lock: threading.Lock = field(default_factory=threading.Lock)


def install(monkeypatch: Any) -> FakeRos:
    """Put the fake modules into ``sys.modules`` for the test; returns the recorder."""
    ros = FakeRos()

    class RosTime:
        def __init__(self, *, seconds: int = 0, nanoseconds: int = 0) -> None:
            self.nanoseconds = int(seconds) * 10**9 + int(nanoseconds)

        def to_msg(self) -> Time:
            return Time(sec=self.nanoseconds // 10**9, nanosec=self.nanoseconds % 10**9)

    class RosClock:
        def now(self) -> RosTime:
            return RosTime(nanoseconds=time.time_ns() + ros.ros_offset_ns)

    class ReliabilityPolicy(enum.IntEnum):
        RELIABLE = 1
        BEST_EFFORT = 2

    class HistoryPolicy(enum.IntEnum):
        KEEP_LAST = 1

    class DurabilityPolicy(enum.IntEnum):
        VOLATILE = 2

    class QoSProfile:
        def __init__(self, **kwargs: Any) -> None:
            if "depth" not in kwargs:
                raise AssertionError("QoSProfile needs a depth with KEEP_LAST")
            self.__dict__.update(kwargs)

    def qos_policy_name_from_kind(policy_kind: int) -> str:
        return {16: "RELIABILITY"}.get(int(policy_kind), "INVALID")

    class PublisherEventCallbacks:
        def __init__(self, *, deadline: Any = None, liveliness: Any = None,
                     incompatible_qos: Any = None, incompatible_type: Any = None,
                     matched: Any = None, use_default_callbacks: bool = True) -> None:
            self.incompatible_qos = incompatible_qos

    class Publisher:
        def __init__(self, msg_type: type, topic: str, qos: Any, events: Any) -> None:
            if not isinstance(qos, (int, QoSProfile)):
                raise AssertionError("qos profile or depth required")
            self.msg_type, self.topic, self.qos, self.events = msg_type, topic, qos, events

        def publish(self, msg: Any) -> None:
            if not isinstance(msg, self.msg_type):
                raise AssertionError(f"publishing {type(msg).__name__} on a "
                                     f"{self.msg_type.__name__} topic")
            with ros.lock:
                ros.published.setdefault(self.topic, []).append(msg)

        def get_subscription_count(self) -> int:
            return 0

    class Node:
        def __init__(self, node_name: str) -> None:
            if not ros.initialized:
                raise RuntimeError("rclpy.init() has not been called")
            self.name = node_name
            self.destroyed = False
            self.publishers: list[Publisher] = []
            ros.nodes.append(self)

        def create_publisher(self, msg_type: type, topic: str, qos_profile: Any, *,
                             event_callbacks: Any = None) -> Publisher:
            pub = Publisher(msg_type, topic, qos_profile, event_callbacks)
            self.publishers.append(pub)
            return pub

        def destroy_publisher(self, publisher: Publisher) -> bool:
            self.publishers.remove(publisher)
            return True

        def get_clock(self) -> RosClock:
            return RosClock()

        def destroy_node(self) -> None:
            if self.publishers:
                raise AssertionError("node destroyed with publishers left")
            self.destroyed = True

    class SingleThreadedExecutor:
        def __init__(self) -> None:
            self._stop = threading.Event()

        def add_node(self, node: Node) -> bool:
            return True

        def spin(self) -> None:
            self._stop.wait()

        def shutdown(self, timeout_sec: float | None = None) -> bool:
            self._stop.set()
            return True

    def init(*, args: Any = None) -> None:
        if ros.initialized:
            raise RuntimeError("rclpy.init() called twice")
        ros.initialized = True
        ros.init_calls += 1

    def ok(*, context: Any = None) -> bool:
        return ros.initialized

    def try_shutdown(*, context: Any = None) -> None:
        ros.initialized = False
        ros.shutdown_calls += 1

    def create_node(node_name: str) -> Node:
        return Node(node_name)

    def mod(name: str, **attrs: Any) -> types.ModuleType:
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        m.__spec__ = importlib.machinery.ModuleSpec(name, None)
        monkeypatch.setitem(sys.modules, name, m)
        return m

    rclpy = mod("rclpy", init=init, ok=ok, try_shutdown=try_shutdown, shutdown=try_shutdown,
                create_node=create_node)
    # a submodule is also an attribute of its package: set through __dict__, as mod() does
    rclpy.__dict__["node"] = mod("rclpy.node", Node=Node)
    rclpy.__dict__["time"] = mod("rclpy.time", Time=RosTime)
    rclpy.__dict__["executors"] = mod("rclpy.executors",
                                      SingleThreadedExecutor=SingleThreadedExecutor)
    rclpy.__dict__["qos"] = mod("rclpy.qos", QoSProfile=QoSProfile,
                                ReliabilityPolicy=ReliabilityPolicy, HistoryPolicy=HistoryPolicy,
                                DurabilityPolicy=DurabilityPolicy,
                                qos_policy_name_from_kind=qos_policy_name_from_kind)
    rclpy.__dict__["event_handler"] = mod("rclpy.event_handler",
                                          PublisherEventCallbacks=PublisherEventCallbacks)
    gm = mod("geometry_msgs")
    gm.__dict__["msg"] = mod(
        "geometry_msgs.msg", PoseWithCovarianceStamped=PoseWithCovarianceStamped,
        PoseWithCovariance=PoseWithCovariance, Pose=Pose, Point=Point, Quaternion=Quaternion,
        TransformStamped=TransformStamped, Transform=Transform, Vector3=Vector3, Twist=Twist,
        TwistWithCovariance=TwistWithCovariance)
    nm = mod("nav_msgs")
    nm.__dict__["msg"] = mod("nav_msgs.msg", Odometry=Odometry)
    bi = mod("builtin_interfaces")
    bi.__dict__["msg"] = mod("builtin_interfaces.msg", Time=Time)
    sm = mod("std_msgs")
    sm.__dict__["msg"] = mod("std_msgs.msg", Header=Header)
    _install_tf2_ros(monkeypatch, ros.transforms, TransformStamped, ros.lock)
    return ros


def _install_tf2_ros(monkeypatch: Any, sent: list[Any], stamped: type,
                     lock: threading.Lock) -> None:
    class TransformBroadcaster:
        def __init__(self, node: Any) -> None:
            self.node = node

        def sendTransform(self, transform: Any) -> None:
            if not isinstance(transform, stamped):
                raise AssertionError("sendTransform needs TransformStamped")
            with lock:
                sent.append(transform)

    m = types.ModuleType("tf2_ros")
    m.__dict__["TransformBroadcaster"] = TransformBroadcaster
    m.__spec__ = importlib.machinery.ModuleSpec("tf2_ros", None)
    monkeypatch.setitem(sys.modules, "tf2_ros", m)


def install_tf2_ros(monkeypatch: Any) -> list[Any]:
    """Only a fake ``tf2_ros`` (on top of the real rclpy); returns the transforms it is sent."""
    from geometry_msgs.msg import TransformStamped as RealTransformStamped
    sent: list[Any] = []
    _install_tf2_ros(monkeypatch, sent, RealTransformStamped, threading.Lock())
    return sent


#: ``(fake module, name)`` of every function and class the fake stands in for, whose
#: signature is checked against the real one
API = ("rclpy.init", "rclpy.ok", "rclpy.try_shutdown", "rclpy.create_node",
       "rclpy.node.Node.create_publisher", "rclpy.node.Node.destroy_publisher",
       "rclpy.node.Node.get_clock", "rclpy.node.Node.destroy_node",
       "rclpy.executors.SingleThreadedExecutor.add_node",
       "rclpy.executors.SingleThreadedExecutor.spin",
       "rclpy.executors.SingleThreadedExecutor.shutdown",
       "rclpy.event_handler.PublisherEventCallbacks", "rclpy.time.Time",
       "rclpy.qos.qos_policy_name_from_kind", "tf2_ros.TransformBroadcaster",
       "tf2_ros.TransformBroadcaster.sendTransform")
