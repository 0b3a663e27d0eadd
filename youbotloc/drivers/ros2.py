"""ROS 2 sources: base odometry and arm joints from a youbot_driver that already runs under ROS 2.

``Ros2Base`` subscribes to ``nav_msgs/Odometry`` (``odom_topic``) and, for the wheel encoders,
to ``sensor_msgs/JointState`` (``joint_states_topic``); ``Ros2Arm`` takes the ``arm_joint_1..5``
entries of ``sensor_msgs/JointState``. Samples are stamped with the message header stamp (the
youBot PC's ROS time, clock ``"remote"``; the timesync issue corrects it) or, with
``stamp: receive``, on the host clock when the message arrives.

The youBot ROS wrapper negates the LF and LB wheel positions in ``joint_states``
(``YouBotOODLWrapper.cpp``); ``negate_wheels`` undoes that before the angles reach youbotloc.

rclpy is imported only when a plugin opens; without ROS 2 sourced the plugin reports
``source /opt/ros/<distro>/setup.bash``. Both plugins of one context share one node.
"""

from __future__ import annotations

import collections
import importlib.util
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from youbotloc.clock import REMOTE
from youbotloc.drivers.api import ArmDriver, BaseDriver
from youbotloc.drivers.mecanum import BaseGeometry
from youbotloc.errors import DeviceTimeoutError, PluginError, UsageError
from youbotloc.types import ARM_JOINTS, BaseSample, JointState, Odometry, WheelState

log = logging.getLogger(__name__)

HINT = "rclpy comes with ROS 2: source /opt/ros/<distro>/setup.bash first"
WHEEL_JOINTS = ("wheel_joint_fl", "wheel_joint_fr", "wheel_joint_bl", "wheel_joint_br")


def _import_ros() -> tuple[Any, Any, Any]:
    try:
        import rclpy
        import rclpy.executors
        from nav_msgs.msg import Odometry as OdometryMsg
        from sensor_msgs.msg import JointState as JointStateMsg
    except ImportError as err:
        raise PluginError(f"ROS 2 plugins need rclpy, nav_msgs and sensor_msgs ({err}); "
                          f"{HINT}") from err
    return rclpy, OdometryMsg, JointStateMsg


def stamp_ns(msg: Any) -> int:
    """``header.stamp`` of a ROS message in integer nanoseconds."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def yaw_of(q: Any) -> float:
    """Yaw (rad) of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2Node:
    """One rclpy node with its executor thread, shared by the ROS 2 plugins of a context."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._users = 0
        self._lock = threading.Lock()
        self._node: Any = None
        self._executor: Any = None
        self._thread: threading.Thread | None = None
        self._inited_rclpy = False
        self._rclpy: Any = None

    def open(self) -> None:
        with self._lock:
            self._users += 1
            if self._node is not None:
                return
            try:
                rclpy, _, _ = _import_ros()
                if not rclpy.ok():
                    rclpy.init(args=None)
                    self._inited_rclpy = True
                self._rclpy = rclpy
                self._node = rclpy.create_node(self.name)
                self._executor = rclpy.executors.SingleThreadedExecutor()
                self._executor.add_node(self._node)
            except Exception:
                self._users -= 1
                raise
            self._thread = threading.Thread(target=self._spin, name="ros2-spin", daemon=True)
            self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception as err:
            log.debug("ROS 2 executor stopped: %s", err)

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                  depth: int = 50) -> Any:
        return self._node.create_subscription(msg_type, topic, callback, depth)

    def close(self) -> None:
        with self._lock:
            self._users -= 1
            if self._users > 0 or self._node is None:
                return
            node, ex, self._node, self._executor = self._node, self._executor, None, None
        try:
            ex.shutdown()
            node.destroy_node()
        finally:
            if self._thread is not None:
                self._thread.join(2.0)
                self._thread = None
            if self._inited_rclpy:
                shutdown = getattr(self._rclpy, "try_shutdown", None) or self._rclpy.shutdown
                shutdown()
                self._inited_rclpy = False


def _node(ctx: Any, name: str) -> Ros2Node:
    node: Ros2Node = ctx.shared(f"ros2:{name}", lambda: Ros2Node(name))
    return node


class _Queue:
    """Samples built in ROS callbacks, taken in order by ``read()``."""

    def __init__(self, size: int) -> None:
        self.q: collections.deque[Any] = collections.deque(maxlen=size)
        self.cond = threading.Condition()
        self.received = 0
        self.dropped = 0
        self.skipped = 0

    def put(self, item: Any) -> None:
        with self.cond:
            if len(self.q) == self.q.maxlen:
                self.dropped += 1
            self.q.append(item)
            self.received += 1
            self.cond.notify_all()

    def take(self, timeout_s: float, what: str, latest: bool = False) -> Any:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not self.q:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeoutError(f"no {what} message for {timeout_s:.1f} s (is "
                                             f"youbot_driver running and ROS_DOMAIN_ID set?)")
                self.cond.wait(remaining)
            if latest:
                item = self.q.pop()
                self.skipped += len(self.q)
                self.q.clear()
                return item
            return self.q.popleft()


@dataclass(frozen=True)
class Ros2BaseConfig:
    """Params of the ``ros2`` base plugin."""

    odom_topic: str = field(default="/odom", metadata={"min_len": 1})
    #: wheel encoders; "" to use odometry only (wheel fields are then zero)
    joint_states_topic: str = "/joint_states"
    wheel_joints: tuple[str, str, str, str] = WHEEL_JOINTS
    #: undo the ROS wrapper's sign flip of LF and LB wheel positions
    negate_wheels: tuple[bool, bool, bool, bool] = (True, False, True, False)
    node_name: str = field(default="youbotloc", metadata={"min_len": 1})
    stamp: Literal["header", "receive"] = "header"
    read_timeout_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 600.0})
    queue: int = field(default=512, metadata={"min": 1})
    #: ``latest``: read() returns the newest unread message's sample; ``queue``: all, in order
    mode: Literal["latest", "queue"] = "latest"
    geometry: BaseGeometry = field(default_factory=BaseGeometry)


@dataclass(frozen=True)
class Ros2ArmConfig:
    """Params of the ``ros2`` arm plugin."""

    joint_states_topic: str = field(default="/joint_states", metadata={"min_len": 1})
    joints: tuple[str, ...] = field(default=ARM_JOINTS, metadata={"min_len": 5, "max_len": 5})
    node_name: str = field(default="youbotloc", metadata={"min_len": 1})
    stamp: Literal["header", "receive"] = "header"
    read_timeout_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 600.0})
    queue: int = field(default=512, metadata={"min": 1})
    #: ``latest``: read() returns the newest unread message's sample; ``queue``: all, in order
    mode: Literal["latest", "queue"] = "latest"


#: ``(message type, topic, callback)`` of one subscription
_Subscription = tuple[Any, str, Callable[[Any], None]]


class _Ros2Device:
    """What the ROS 2 base and arm share: the context's node, a sample queue, subscriptions."""

    config: Any

    def __init__(self, config: Any, ctx: Any) -> None:
        self.config = config
        self.ctx = ctx
        self.node = _node(ctx, config.node_name)
        self.queue = _Queue(config.queue)
        self._subs: list[Any] = []
        self._open = False

    def _subscriptions(self, odom_t: Any, js_t: Any) -> list[_Subscription]:
        """``(message type, topic, callback)`` of each subscription ``open()`` makes."""
        raise NotImplementedError

    def open(self) -> None:
        if self._open:
            return
        self.node.open()
        _, odom_t, js_t = _import_ros()
        for msg_type, topic, callback in self._subscriptions(odom_t, js_t):
            self._subs.append(self.node.subscribe(msg_type, topic, callback))
        self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            self.node.close()

    def _take(self, what: str) -> Any:
        """The next sample as ``config.mode`` picks it, waiting up to ``read_timeout_s``."""
        return self.queue.take(self.config.read_timeout_s, what, self.config.mode == "latest")

    @classmethod
    def check_available(cls) -> str | None:
        for mod in ("rclpy", "nav_msgs", "sensor_msgs"):
            try:
                if importlib.util.find_spec(mod) is None:
                    return f"{mod} is not importable; {HINT}"
            except (ImportError, ValueError):
                return f"{mod} is not importable; {HINT}"
        return None

    def _stamp(self, msg: Any) -> tuple[int, str]:
        if self.config.stamp == "receive":
            return self.ctx.clock.now_ns(), self.ctx.clock.name
        return stamp_ns(msg), REMOTE


class Ros2Base(_Ros2Device, BaseDriver):
    """``ros2`` base: ``nav_msgs/Odometry`` plus the wheel joint states; read-only."""

    Config = Ros2BaseConfig

    def __init__(self, config: Ros2BaseConfig, ctx: Any) -> None:
        super().__init__(config, ctx)
        self._wheels: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._lock = threading.Lock()

    def _subscriptions(self, odom_t: Any, js_t: Any) -> list[_Subscription]:
        subs: list[_Subscription] = [
            (odom_t, self.config.odom_topic, self._on_odom)]
        if self.config.joint_states_topic:
            subs.append((js_t, self.config.joint_states_topic, self._on_joints))
        return subs

    def _on_joints(self, msg: Any) -> None:
        names = list(msg.name)
        try:
            idx = [names.index(j) for j in self.config.wheel_joints]
        except ValueError:
            return  # a JointState without the wheels (e.g. arm only)
        pos = [float(msg.position[i]) if i < len(msg.position) else 0.0 for i in idx]
        vel = [float(msg.velocity[i]) if i < len(msg.velocity) else 0.0 for i in idx]
        sign = [-1.0 if n else 1.0 for n in self.config.negate_wheels]
        with self._lock:
            self._wheels = (tuple(p * s for p, s in zip(pos, sign)),
                            tuple(v * s for v, s in zip(vel, sign)))

    def _on_odom(self, msg: Any) -> None:
        try:
            t, clock = self._stamp(msg)
            p, tw = msg.pose.pose, msg.twist.twist
            odo = Odometry(t, clock, float(p.position.x), float(p.position.y),
                           yaw_of(p.orientation), float(tw.linear.x), float(tw.linear.y),
                           float(tw.angular.z))
        except (AttributeError, TypeError, ValueError) as err:
            log.warning("ros2 base: malformed Odometry message dropped: %s", err)
            return
        with self._lock:
            wheels = self._wheels
        geo = self.config.geometry
        angles: tuple[float, ...]
        vel: tuple[float, ...]
        if wheels is None:
            angles, vel = (0.0,) * 4, (0.0,) * 4
        else:
            angles, vel = wheels
        ticks = tuple(int(round(geo.rad_to_ticks(a, i))) & 0xFFFFFFFF for i, a in
                      enumerate(angles))
        ticks = tuple(v - (1 << 32) if v >= 1 << 31 else v for v in ticks)
        ws = WheelState(t, clock, ticks, tuple(angles), tuple(vel))  # type: ignore[arg-type]
        self.queue.put(BaseSample(ws, odo))

    def read(self) -> BaseSample:
        sample: BaseSample = self._take(f"Odometry on {self.config.odom_topic}")
        return sample

    def describe(self) -> dict[str, Any]:
        return {"plugin": "Ros2Base", "odom_topic": self.config.odom_topic,
                "joint_states_topic": self.config.joint_states_topic,
                "received": self.queue.received, "dropped": self.queue.dropped}


class Ros2Arm(_Ros2Device, ArmDriver):
    """``ros2`` arm: the five arm joints from ``sensor_msgs/JointState``; read-only."""

    Config = Ros2ArmConfig

    def _subscriptions(self, odom_t: Any, js_t: Any) -> list[_Subscription]:
        return [(js_t, self.config.joint_states_topic, self._on_joints)]

    def _on_joints(self, msg: Any) -> None:
        names = list(msg.name)
        try:
            idx = [names.index(j) for j in self.config.joints]
        except ValueError:
            return  # wheels only
        try:
            t, clock = self._stamp(msg)
            pos = tuple(float(msg.position[i]) for i in idx)
            vel = tuple(float(msg.velocity[i]) if i < len(msg.velocity) else 0.0 for i in idx)
        except (AttributeError, IndexError, TypeError, ValueError) as err:
            log.warning("ros2 arm: malformed JointState dropped: %s", err)
            return
        self.queue.put(JointState(t, clock, pos, vel))

    def read(self) -> JointState:
        state: JointState = self._take(f"arm JointState on {self.config.joint_states_topic}")
        return state

    def command_positions(self, q: Sequence[float]) -> None:
        raise UsageError("the ros2 arm plugin is read-only: move the arm through youbot_driver's "
                         "ROS interface, or use the tmcl/ethercat/shim arm plugins")

    def describe(self) -> dict[str, Any]:
        return {"plugin": "Ros2Arm", "joint_states_topic": self.config.joint_states_topic,
                "received": self.queue.received, "dropped": self.queue.dropped}
