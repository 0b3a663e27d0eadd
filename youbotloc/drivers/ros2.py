"""ROS 2 sources: base odometry and arm joints from a youbot_driver that already runs under ROS 2.

``Ros2Base`` subscribes to ``nav_msgs/Odometry`` (``odom_topic``) and, for the wheel encoders,
to ``sensor_msgs/JointState`` (``joint_states_topic``); ``Ros2Arm`` takes the ``arm_joint_1..5``
entries of ``sensor_msgs/JointState``. Samples are stamped with the message header stamp (the
youBot PC's ROS time, clock ``"remote"``; the timesync issue corrects it) or, with
``stamp: receive``, on the host clock when the message arrives.

The youBot ROS wrapper negates the LF and LB wheel positions in ``joint_states``
(``YouBotOODLWrapper.cpp``); ``negate_wheels`` undoes that before the angles reach youbotloc.

rclpy comes from a sourced ROS 2 (``/opt/ros/<distro>``) or, on Linux x86-64, from the Jazzy
wheels on PyPI (``pip install 'youbotloc[ros2]'``). Those wheels need ``LD_LIBRARY_PATH`` to
name their libraries before the interpreter starts; their ``ros_wheels_bootstrapper`` sets it
and re-executes Python once, at start-up. :func:`import_failure` tells that case apart.

This module also holds what the ROS 2 sink shares with the sources: :class:`Ros2Node` (one
node and its executor thread per context and node name), :func:`qos_profile`, and
:class:`QosWatch`, which turns rclpy's incompatible-QoS and message-lost events into one
clear log line and counters instead of silence. rclpy is imported only when a plugin opens.
"""

from __future__ import annotations

import collections
import importlib
import importlib.metadata
import inspect
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Literal

from youbotloc.clock import REMOTE
from youbotloc.config import Config as Setup
from youbotloc.config import PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers.doctor import same_link_as_base
from youbotloc.errors import DeviceIOError, DeviceTimeoutError, PluginError, UsageError
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.registry import DeviceContext
from youbotloc.types import ARM_JOINTS, BaseSample, JointState, Odometry, WheelState
from youbotloc.youbot.mecanum import BaseGeometry

log = logging.getLogger(__name__)

HINT = ("rclpy comes with ROS 2: on Linux x86-64 pip install 'youbotloc[ros2]' (the Jazzy "
        "wheels), or source /opt/ros/<distro>/setup.bash first")
#: the PyPI distribution of rclpy's wheel (the ``ros2`` extra pulls it in)
WHEEL_DIST = "ros-rclpy"
WHEEL_ENV_HINT = ("the ROS 2 wheels are installed, but their libraries were not on "
                  "LD_LIBRARY_PATH when Python started: ros_wheels_bootstrapper sets it at "
                  "start-up, so run the virtualenv's own python or youbotloc (not python -S), "
                  "and do not set _ROS_WHEELS_BOOTSTRAP_COMPLETE yourself")
WHEEL_JOINTS = ("wheel_joint_fl", "wheel_joint_fr", "wheel_joint_bl", "wheel_joint_br")
Reliability = Literal["reliable", "best_effort"]


def wheels_installed() -> bool:
    """Whether rclpy's PyPI wheel is installed in this environment."""
    try:
        importlib.metadata.version(WHEEL_DIST)
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


def import_failure(err: ImportError) -> str:
    """Why a ROS 2 module did not import, and what to do about it (one line)."""
    text = (str(err).splitlines() or [type(err).__name__])[0]  # rclpy adds a paragraph
    if "shared object" in text and wheels_installed():
        return f"{text}: {WHEEL_ENV_HINT}"
    return f"{text}; {HINT}"


def import_ros(*names: str) -> list[ModuleType]:
    """Import the ROS 2 modules ``names``; a :class:`PluginError` with the fix if one fails."""
    try:
        return [importlib.import_module(n) for n in names]
    except ImportError as err:
        pkgs = ", ".join(sorted({n.split(".")[0] for n in names}))
        raise PluginError(f"ROS 2 plugins need {pkgs} ({import_failure(err)})") from err


def ros_unavailable(*names: str) -> str | None:
    """``None`` when the ROS 2 modules ``names`` import here, else why not (for doctor)."""
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as err:
            return f"{name.split('.')[0]} is not importable: {import_failure(err)}"
    return None


def stamp_ns(msg: Any) -> int:
    """``header.stamp`` of a ROS message in integer nanoseconds."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def yaw_of(q: Any) -> float:
    """Yaw (rad) of a ``geometry_msgs/Quaternion``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def qos_profile(depth: int, reliability: Reliability) -> Any:
    """A keep-last ``depth`` QoS profile, reliable or best-effort, volatile."""
    qos = importlib.import_module("rclpy.qos")
    rel = (qos.ReliabilityPolicy.RELIABLE if reliability == "reliable"
           else qos.ReliabilityPolicy.BEST_EFFORT)
    return qos.QoSProfile(depth=depth, history=qos.HistoryPolicy.KEEP_LAST, reliability=rel,
                          durability=qos.DurabilityPolicy.VOLATILE)


class QosWatch:
    """The middleware events of one publisher or subscription, said and counted.

    An incompatible QoS (the classic: a best-effort publisher and a reliable subscription)
    makes DDS deliver nothing, silently. rclpy reports it as an event: this class logs one
    warning per newly seen incompatible peer, naming the policy and the fix, and keeps the
    count so a read timeout can say why nothing arrived. Lost messages are counted too.
    """

    def __init__(self, who: str, topic: str, side: Literal["publisher", "subscription"],
                 reliability: Reliability) -> None:
        self.who, self.topic, self.side, self.reliability = who, topic, side, reliability
        self.incompatible = 0
        self.policy = ""
        self.lost = 0

    def message(self) -> str:
        """The one-line explanation of the last incompatibility seen."""
        if self.side == "subscription":
            text = (f"{self.who}: a publisher on {self.topic} offers QoS incompatible with this "
                    f"{self.reliability} subscription ({self.policy}); no messages arrive "
                    f"from it")
            if "RELIABILITY" in self.policy and self.reliability == "reliable":
                text += ": it publishes best-effort, set qos: best_effort here"
            return text
        text = (f"{self.who}: a subscriber of {self.topic} requests QoS this {self.reliability} "
                f"publisher does not offer ({self.policy}); it receives nothing")
        if "RELIABILITY" in self.policy and self.reliability == "best_effort":
            text += ": it requests reliable, set qos: reliable here or best-effort there"
        return text

    def _on_incompatible(self, info: Any) -> None:
        qos = importlib.import_module("rclpy.qos")
        name = getattr(qos, "qos_policy_name_from_kind", str)
        self.policy = str(name(info.last_policy_kind))
        self.incompatible = int(info.total_count)
        if int(info.total_count_change) > 0:
            log.warning("%s", self.message())

    def _on_lost(self, info: Any) -> None:
        before, self.lost = self.lost, int(info.total_count)
        if before == 0 or self.lost // 100 > before // 100:
            log.warning("%s: %d messages on %s lost in transport so far", self.who, self.lost,
                        self.topic)

    def callbacks(self, lost: bool = True) -> Any:
        """The ``event_callbacks`` argument for ``create_publisher``/``create_subscription``
        (``None`` where this rclpy has no such events)."""
        ev = None
        for name in ("rclpy.event_handler", "rclpy.qos_event"):  # Iron and later; Humble
            try:
                ev = importlib.import_module(name)
                break
            except ImportError:
                continue
        if ev is None:
            return None
        cls = (ev.SubscriptionEventCallbacks if self.side == "subscription"
               else ev.PublisherEventCallbacks)
        wanted = {"incompatible_qos": self._on_incompatible}
        if lost and self.side == "subscription":
            wanted["message_lost"] = self._on_lost
        known = inspect.signature(cls).parameters
        return cls(**{k: v for k, v in wanted.items() if k in known})


def _with_events(create: Callable[..., Any], watch: QosWatch | None, *args: Any) -> Any:
    """``create(*args, event_callbacks=...)``, with fewer events where the RMW lacks some."""
    if watch is None:
        return create(*args)
    for lost in (True, False):
        events = watch.callbacks(lost)
        if events is None:
            break
        try:
            return create(*args, event_callbacks=events)
        except Exception as err:  # UnsupportedEventTypeError: this RMW lacks the event
            if type(err).__name__ != "UnsupportedEventTypeError":
                raise
    log.warning("%s: this RMW reports no QoS events: a QoS mismatch on %s stays silent",
                watch.who, watch.topic)
    return create(*args)


class Ros2Node:
    """One rclpy node with its executor thread, shared by the ROS 2 plugins of a context.

    The executor runs subscription callbacks and the QoS events of publishers and
    subscriptions alike, so the sink's publishers get their events too.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._users = 0
        self._lock = threading.Lock()
        self._node: Any = None
        self._executor: Any = None
        self._thread: threading.Thread | None = None
        self._inited_rclpy = False
        self._rclpy: Any = None

    @property
    def node(self) -> Any:
        """The rclpy node (``None`` while closed)."""
        return self._node

    def open(self) -> None:
        with self._lock:
            self._users += 1
            if self._node is not None:
                return
            try:
                rclpy, _ = import_ros("rclpy", "rclpy.executors")
                self._rclpy = rclpy
                try:
                    if not rclpy.ok():
                        rclpy.init(args=None)
                        self._inited_rclpy = True
                    self._node = rclpy.create_node(self.name)
                    self._executor = rclpy.executors.SingleThreadedExecutor()
                    self._executor.add_node(self._node)
                except Exception as err:  # RCLError & co: a bad RMW_IMPLEMENTATION, name, ...
                    self._shutdown_rclpy()
                    raise DeviceIOError(f"ROS 2: cannot start node {self.name!r}: {err}") \
                        from err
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

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: Any,
                  watch: QosWatch | None = None) -> Any:
        return _with_events(self._node.create_subscription, watch, msg_type, topic, callback,
                            qos)

    def publisher(self, msg_type: Any, topic: str, qos: Any,
                  watch: QosWatch | None = None) -> Any:
        return _with_events(self._node.create_publisher, watch, msg_type, topic, qos)

    def _shutdown_rclpy(self) -> None:
        if self._inited_rclpy:
            shutdown = getattr(self._rclpy, "try_shutdown", None) or self._rclpy.shutdown
            shutdown()  # try_shutdown is Humble and later
            self._inited_rclpy = False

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
            self._shutdown_rclpy()


def shared_node(ctx: DeviceContext | None, name: str) -> Ros2Node:
    """The context's :class:`Ros2Node` called ``name`` (a new one without a context)."""
    if ctx is None:
        return Ros2Node(name)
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

    def take(self, timeout_s: float, what: str, latest: bool = False,
             why: Callable[[], str] = lambda: "") -> Any:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not self.q:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    reason = why() or ("is youbot_driver running, with the same ROS_DOMAIN_ID "
                                       "and discovery range?")
                    raise DeviceTimeoutError(f"no {what} message for {timeout_s:.1f} s "
                                             f"({reason})")
                self.cond.wait(remaining)
            if latest:
                item = self.q.pop()
                self.skipped += len(self.q)
                self.q.clear()
                return item
            return self.q.popleft()


@dataclass(frozen=True)
class Ros2SubscriberConfig:
    """The params the ``ros2`` base and arm plugins share: their node, the stamps they keep,
    the read timeout, the queue of samples and the subscriptions' QoS."""

    node_name: str = field(default="youbotloc", metadata={"min_len": 1})
    stamp: Literal["header", "receive"] = "header"
    read_timeout_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 600.0})
    queue: int = field(default=512, metadata={"min": 1})
    #: ``latest``: read() returns the newest unread message's sample; ``queue``: all, in order
    mode: Literal["latest", "queue"] = "latest"
    #: ``best_effort`` also takes best-effort publishers (a reliable one cannot)
    qos: Reliability = "reliable"
    qos_depth: int = field(default=50, metadata={"min": 1, "max": 10000})


@dataclass(frozen=True)
class Ros2BaseConfig(Ros2SubscriberConfig):
    """Params of the ``ros2`` base plugin."""

    odom_topic: str = field(default="/odom", metadata={"min_len": 1})
    #: wheel encoders; "" to use odometry only (wheel fields are then zero)
    joint_states_topic: str = "/joint_states"
    wheel_joints: tuple[str, str, str, str] = WHEEL_JOINTS
    #: undo the ROS wrapper's sign flip of LF and LB wheel positions
    negate_wheels: tuple[bool, bool, bool, bool] = (True, False, True, False)
    geometry: BaseGeometry = field(default_factory=BaseGeometry)


@dataclass(frozen=True)
class Ros2ArmConfig(Ros2SubscriberConfig):
    """Params of the ``ros2`` arm plugin."""

    joint_states_topic: str = field(default="/joint_states", metadata={"min_len": 1})
    joints: tuple[str, ...] = field(default=ARM_JOINTS, metadata={"min_len": 5, "max_len": 5})


#: ``(message type, topic, callback)`` of one subscription
_Subscription = tuple[Any, str, Callable[[Any], None]]


class _Ros2Device:
    """What the ROS 2 base and arm share: the context's node, a sample queue, subscriptions."""

    config: Any
    who = "ros2"

    def __init__(self, config: Any, ctx: DeviceContext) -> None:
        self.config = config
        self.ctx = ctx
        self.node = shared_node(ctx, config.node_name)
        self.queue = _Queue(config.queue)
        self.watches: list[QosWatch] = []
        self._subs: list[Any] = []
        self._open = False

    def _subscriptions(self, odom_t: Any, js_t: Any) -> list[_Subscription]:
        """``(message type, topic, callback)`` of each subscription ``open()`` makes."""
        raise NotImplementedError

    def open(self) -> None:
        if self._open:
            return
        _, nav, sensor = import_ros("rclpy.qos", "nav_msgs.msg", "sensor_msgs.msg")
        self.node.open()
        try:
            qos = qos_profile(self.config.qos_depth, self.config.qos)
            for msg_type, topic, callback in self._subscriptions(nav.Odometry, sensor.JointState):
                watch = QosWatch(self.who, topic, "subscription", self.config.qos)
                self.watches.append(watch)
                self._subs.append(self.node.subscribe(msg_type, topic, callback, qos, watch))
        except Exception:
            self.node.close()
            raise
        self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            node = self.node.node
            for sub in self._subs:
                if node is not None:
                    node.destroy_subscription(sub)
            self._subs.clear()
            self.node.close()

    def _why_silent(self) -> str:
        bad = [w for w in self.watches if w.incompatible]
        return bad[0].message() if bad else ""

    def _take(self, what: str) -> Any:
        """The next sample as ``config.mode`` picks it, waiting up to ``read_timeout_s``."""
        return self.queue.take(self.config.read_timeout_s, what, self.config.mode == "latest",
                               self._why_silent)

    def _counters(self) -> dict[str, int]:
        return {"received": self.queue.received, "dropped": self.queue.dropped,
                "skipped": self.queue.skipped, "lost": sum(w.lost for w in self.watches),
                "incompatible_qos": sum(w.incompatible for w in self.watches)}

    @classmethod
    def check_available(cls) -> str | None:
        return ros_unavailable("rclpy", "nav_msgs.msg", "sensor_msgs.msg")

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return ros2_link_checks(kind, spec, cfg)

    def _stamp(self, msg: Any) -> tuple[int, str]:
        if self.config.stamp == "receive":
            return self.ctx.clock.now_ns(), self.ctx.clock.name
        return stamp_ns(msg), REMOTE


class Ros2Base(_Ros2Device, BaseDriver):
    """``ros2`` base: ``nav_msgs/Odometry`` plus the wheel joint states; read-only."""

    Config = Ros2BaseConfig
    who = "ros2 base"

    def __init__(self, config: Ros2BaseConfig, ctx: DeviceContext) -> None:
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
                "joint_states_topic": self.config.joint_states_topic, **self._counters()}


class Ros2Arm(_Ros2Device, ArmDriver):
    """``ros2`` arm: the five arm joints from ``sensor_msgs/JointState``; read-only."""

    Config = Ros2ArmConfig
    who = "ros2 arm"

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
                **self._counters()}


def ros2_link_checks(kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
    """``youbotloc doctor`` for a ROS 2 section: rclpy and the message packages import."""
    if same_link_as_base(kind, spec, cfg):
        return []
    reason = Ros2Base.check_available()
    if reason:
        return [Check(f"{kind} ROS 2", "fail", reason, HINT)]
    return [Check(f"{kind} ROS 2", "ok")]
