"""A fake rclpy for subscriptions (plus nav_msgs / sensor_msgs message classes).

``ros = install(monkeypatch)`` puts ``rclpy``, ``rclpy.executors``, ``nav_msgs.msg`` and
``sensor_msgs.msg`` into ``sys.modules``. ``ros.publish(topic, msg)`` hands a message to every
subscription on that topic; callbacks run on the executor's spin thread, as in rclpy.
``ros.odometry(...)`` and ``ros.joint_state(...)`` build messages. The publishing side of the
runtime's sink has its own fake (``tests/fakes/rclpy_pub.py``).
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import types
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import pytest


def _ns(**kw: Any) -> types.SimpleNamespace:
    return types.SimpleNamespace(**kw)


class Odometry:
    """nav_msgs/Odometry with the fields youbotloc reads."""

    def __init__(self) -> None:
        self.header = _ns(stamp=_ns(sec=0, nanosec=0), frame_id="odom")
        self.child_frame_id = "base_footprint"
        self.pose = _ns(pose=_ns(position=_ns(x=0.0, y=0.0, z=0.0),
                                 orientation=_ns(x=0.0, y=0.0, z=0.0, w=1.0)),
                        covariance=[0.0] * 36)
        self.twist = _ns(twist=_ns(linear=_ns(x=0.0, y=0.0, z=0.0),
                                   angular=_ns(x=0.0, y=0.0, z=0.0)), covariance=[0.0] * 36)


class JointState:
    """sensor_msgs/JointState."""

    def __init__(self) -> None:
        self.header = _ns(stamp=_ns(sec=0, nanosec=0), frame_id="")
        self.name: list[str] = []
        self.position: list[float] = []
        self.velocity: list[float] = []
        self.effort: list[float] = []


class FakeRos:
    """The state of the fake ROS graph."""

    def __init__(self) -> None:
        self.subscriptions: dict[str, list[tuple[Any, Callable[[Any], None]]]] = defaultdict(list)
        self.nodes: list[Any] = []
        self.initialised = False
        self.init_calls = 0
        self.shutdown_calls = 0
        self.inbox: queue.Queue[tuple[Callable[[Any], None], Any] | None] = queue.Queue()
        self.delivered = threading.Event()

    # -- building messages ------------------------------------------------------------------

    @staticmethod
    def odometry(t_ns: int, x: float, y: float, yaw: float, vx: float = 0.0, vy: float = 0.0,
                 wz: float = 0.0) -> Odometry:
        m = Odometry()
        m.header.stamp = _ns(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        p = m.pose.pose
        p.position.x, p.position.y = x, y
        p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        tw = m.twist.twist
        tw.linear.x, tw.linear.y, tw.angular.z = vx, vy, wz
        return m

    @staticmethod
    def joint_state(t_ns: int, names: list[str], position: list[float],
                    velocity: list[float] | None = None) -> JointState:
        m = JointState()
        m.header.stamp = _ns(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        m.name, m.position, m.velocity = list(names), list(position), list(velocity or [])
        return m

    # -- graph ------------------------------------------------------------------------------

    def publish(self, topic: str, msg: Any) -> int:
        """Queue ``msg`` for every subscriber of ``topic``; returns how many."""
        subs = list(self.subscriptions.get(topic, []))
        for msg_type, cb in subs:
            if not isinstance(msg, msg_type):
                raise TypeError(f"{topic}: subscriber expects {msg_type.__name__}")
            self.inbox.put((cb, msg))
        return len(subs)

    def module(self) -> dict[str, types.ModuleType]:
        ros = self
        rclpy = types.ModuleType("rclpy")
        executors = types.ModuleType("rclpy.executors")

        class Node:
            def __init__(self, name: str) -> None:
                self.name = name
                self.destroyed = False

            def create_subscription(self, msg_type: Any, topic: str,
                                    callback: Callable[[Any], None], qos: Any) -> Any:
                if not ros.initialised:
                    raise RuntimeError("rclpy.init() was not called")
                ros.subscriptions[topic].append((msg_type, callback))
                return _ns(topic=topic)

            def destroy_node(self) -> None:
                self.destroyed = True

        class SingleThreadedExecutor:
            def __init__(self) -> None:
                self.nodes: list[Any] = []
                self._stop = threading.Event()

            def add_node(self, node: Any) -> None:
                self.nodes.append(node)

            def spin(self) -> None:
                while not self._stop.is_set():
                    try:
                        item = ros.inbox.get(timeout=0.02)
                    except queue.Empty:
                        continue
                    if item is None:
                        break
                    cb, msg = item
                    cb(msg)
                    ros.delivered.set()

            def shutdown(self, timeout_sec: float | None = None) -> bool:
                self._stop.set()
                return True

        def init(args: Any = None, context: Any = None) -> None:
            if ros.initialised:
                raise RuntimeError("rclpy.init() called twice")
            ros.initialised = True
            ros.init_calls += 1

        def ok(context: Any = None) -> bool:
            return ros.initialised

        def create_node(name: str, **kw: Any) -> Any:
            if not ros.initialised:
                raise RuntimeError("rclpy.init() was not called")
            node = Node(name)
            ros.nodes.append(node)
            return node

        def shutdown(context: Any = None) -> None:
            ros.initialised = False
            ros.shutdown_calls += 1

        rclpy.init, rclpy.ok, rclpy.create_node = init, ok, create_node  # type: ignore[attr-defined]
        rclpy.shutdown = rclpy.try_shutdown = shutdown  # type: ignore[attr-defined]
        executors.SingleThreadedExecutor = SingleThreadedExecutor  # type: ignore[attr-defined]
        rclpy.executors = executors  # type: ignore[attr-defined]
        rclpy.node = _ns(Node=Node)  # type: ignore[attr-defined]
        nav = types.ModuleType("nav_msgs")
        nav_msg = types.ModuleType("nav_msgs.msg")
        nav_msg.Odometry = Odometry  # type: ignore[attr-defined]
        nav.msg = nav_msg  # type: ignore[attr-defined]
        sen = types.ModuleType("sensor_msgs")
        sen_msg = types.ModuleType("sensor_msgs.msg")
        sen_msg.JointState = JointState  # type: ignore[attr-defined]
        sen.msg = sen_msg  # type: ignore[attr-defined]
        return {"rclpy": rclpy, "rclpy.executors": executors, "nav_msgs": nav,
                "nav_msgs.msg": nav_msg, "sensor_msgs": sen, "sensor_msgs.msg": sen_msg}


def install(monkeypatch: pytest.MonkeyPatch) -> FakeRos:
    """Put the fake ROS 2 modules into ``sys.modules`` for one test."""
    ros = FakeRos()
    for name, mod in ros.module().items():
        monkeypatch.setitem(sys.modules, name, mod)
    return ros
