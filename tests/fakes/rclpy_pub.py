"""A fake ROS 2 Python client (rclpy + the message packages the ros2 sink uses).

It records what is published instead of talking DDS. Install it for one test with
``ros = install(monkeypatch)``; then ``ros.published["youbotloc/pose"]`` is the list of messages
sent on that topic and ``ros.transforms`` the TF transforms. Messages check their field types
the way the generated Python classes do (assigning a str to a float field raises).
"""

from __future__ import annotations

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
    _types = {"sec": int, "nanosec": int}

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "nanosec" and not 0 <= value < 1_000_000_000:
            raise AssertionError(f"nanosec out of range: {value}")
        super().__setattr__(name, value)


class Header(_Msg):
    _types = {"stamp": Time, "frame_id": str}


class Point(_Msg):
    _types = {"x": float, "y": float, "z": float}


class Vector3(_Msg):
    _types = {"x": float, "y": float, "z": float}


class Quaternion(_Msg):
    _types = {"x": float, "y": float, "z": float, "w": float}

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        if "w" not in kw:
            self.w = 1.0


class Pose(_Msg):
    _types = {"position": Point, "orientation": Quaternion}


class PoseWithCovariance(_Msg):
    _types = {"pose": Pose, "covariance": ("array36", lambda: [0.0] * 36)}


class PoseWithCovarianceStamped(_Msg):
    _types = {"header": Header, "pose": PoseWithCovariance}


class Transform(_Msg):
    _types = {"translation": Vector3, "rotation": Quaternion}


class TransformStamped(_Msg):
    _types = {"header": Header, "child_frame_id": str, "transform": Transform}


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
        def __init__(self, nanoseconds: int = 0) -> None:
            self.nanoseconds = int(nanoseconds)

        def to_msg(self) -> Time:
            return Time(sec=self.nanoseconds // 10**9, nanosec=self.nanoseconds % 10**9)

    class RosClock:
        def now(self) -> RosTime:
            return RosTime(time.time_ns() + ros.ros_offset_ns)

    class Publisher:
        def __init__(self, msg_type: type, topic: str, qos: Any) -> None:
            if not isinstance(qos, int) and qos is None:
                raise AssertionError("qos profile or depth required")
            self.msg_type, self.topic = msg_type, topic

        def publish(self, msg: Any) -> None:
            if not isinstance(msg, self.msg_type):
                raise AssertionError(f"publishing {type(msg).__name__} on a "
                                     f"{self.msg_type.__name__} topic")
            with ros.lock:
                ros.published.setdefault(self.topic, []).append(msg)

    class Node:
        def __init__(self, name: str) -> None:
            if not ros.initialized:
                raise RuntimeError("rclpy.init() has not been called")
            self.name = name
            self.destroyed = False
            ros.nodes.append(self)

        def create_publisher(self, msg_type: type, topic: str, qos: Any) -> Publisher:
            return Publisher(msg_type, topic, qos)

        def get_clock(self) -> RosClock:
            return RosClock()

        def destroy_node(self) -> None:
            self.destroyed = True

    class TransformBroadcaster:
        def __init__(self, node: Node) -> None:
            self.node = node

        def sendTransform(self, t: TransformStamped) -> None:
            if not isinstance(t, TransformStamped):
                raise AssertionError("sendTransform needs TransformStamped")
            with ros.lock:
                ros.transforms.append(t)

    def init(args: Any = None) -> None:
        if ros.initialized:
            raise RuntimeError("rclpy.init() called twice")
        ros.initialized = True
        ros.init_calls += 1

    def ok() -> bool:
        return ros.initialized

    def try_shutdown() -> None:
        ros.initialized = False
        ros.shutdown_calls += 1

    def mod(name: str, **attrs: Any) -> types.ModuleType:
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        m.__spec__ = importlib.machinery.ModuleSpec(name, None)
        monkeypatch.setitem(sys.modules, name, m)
        return m

    rclpy = mod("rclpy", init=init, ok=ok, try_shutdown=try_shutdown, shutdown=try_shutdown)
    rclpy.node = mod("rclpy.node", Node=Node)
    rclpy.time = mod("rclpy.time", Time=RosTime)
    gm = mod("geometry_msgs")
    gm.msg = mod("geometry_msgs.msg", PoseWithCovarianceStamped=PoseWithCovarianceStamped,
                 PoseWithCovariance=PoseWithCovariance, Pose=Pose, Point=Point,
                 Quaternion=Quaternion, TransformStamped=TransformStamped, Transform=Transform,
                 Vector3=Vector3)
    bi = mod("builtin_interfaces")
    bi.msg = mod("builtin_interfaces.msg", Time=Time)
    sm = mod("std_msgs")
    sm.msg = mod("std_msgs.msg", Header=Header)
    mod("tf2_ros", TransformBroadcaster=TransformBroadcaster)
    return ros
