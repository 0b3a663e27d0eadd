"""Where the runtime's poses go: JSON lines, UDP datagrams, ROS 2 topics and TF.

Every sink writes on its own thread behind a one-pose-per-stream slot: :meth:`publish` never
blocks, and when the output is slower than the runtime the older pose is replaced by the newer
one and counted in :attr:`BackgroundSink.dropped` (a slow sink drops, it never queues).

Streams: a pose's ``source`` is ``"cnn"`` (a raw model output), ``"geometric"`` (a map
localizer fix) or ``"fused"`` (the odometry filter). The runtime sets
:attr:`~youbotloc.interfaces.PoseSink.primary_source` before ``open()``: ``"fused"`` when
fusion is on, else ``"cnn"``; and :attr:`~youbotloc.interfaces.PoseSink.synchronous` when it
runs offline (virtual clock, or a replay that waits for its consumer).

The JSON outputs (JSON lines, UDP) never carry NaN or infinity, which are not JSON: such a
pose is refused and counted (:attr:`BackgroundSink.refused`).
"""

from __future__ import annotations

import importlib
import json
import logging
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, ClassVar, Literal

from youbotloc import registry
from youbotloc.clock import Clock
from youbotloc.doctor import Check
from youbotloc.drivers.ros2 import QosWatch, import_ros, qos_profile, ros_unavailable, shared_node
from youbotloc.errors import ConfigError, DeviceIOError, PluginError, YoubotlocError
from youbotloc.interfaces import PoseSink
from youbotloc.types import Pose2D, PoseEstimate

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec

log = logging.getLogger(__name__)

SOURCES = ("cnn", "geometric", "fused")


def pose_record(pose: PoseEstimate) -> dict[str, Any]:
    """The JSON object of one pose (the JSON-lines and UDP format)."""
    d = pose.to_dict()
    d["covariance"] = list(d["covariance"])
    return d


def pose_json(pose: PoseEstimate) -> str | None:
    """:func:`pose_record` as compact JSON, or ``None`` when a number in it is not finite
    (NaN and infinity are not JSON)."""
    try:
        return json.dumps(pose_record(pose), separators=(",", ":"), allow_nan=False)
    except ValueError:
        return None


class BackgroundSink(PoseSink):
    """Base of the built-in sinks: a writer thread fed through a newest-only slot per stream.

    Subclasses implement :meth:`_open`, :meth:`_write` and optionally :meth:`_write_map_odom`
    and :meth:`_close`; ``_write`` runs only on the writer thread.
    """

    #: how long close() waits for the writer to finish the poses still in the slot.
    close_timeout_s: ClassVar[float] = 2.0

    def __init__(self, sources: tuple[str, ...] = SOURCES) -> None:
        self.sources = sources
        self._cond = threading.Condition()
        self._slot: dict[str, Any] = {}
        self._thread: threading.Thread | None = None
        self._stop = False
        self.published = 0
        self.dropped = 0
        self.errors = 0
        #: poses refused because a number in them is not finite
        self.refused = 0

    def open(self) -> None:
        if self._thread is not None:
            return
        self._open()
        if self.synchronous:
            return
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name=f"sink-{type(self).__name__}",
                                        daemon=True)
        self._thread.start()

    def _put(self, key: str, item: Any) -> None:
        if self.synchronous:
            with self._cond:
                self._deliver(key, item)
            return
        with self._cond:
            if key in self._slot:
                self.dropped += 1
            self._slot[key] = item
            self._cond.notify()

    def publish(self, pose: PoseEstimate) -> None:
        if pose.source in self.sources:
            self._put(pose.source, pose)

    def publish_map_odom(self, t_ns: int, map_odom: Pose2D) -> None:
        """The filter's ``map -> odom`` transform at odometry time ``t_ns`` (host clock)."""
        self._put("map_odom", (t_ns, map_odom))

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._slot and not self._stop:
                    self._cond.wait()
                if not self._slot and self._stop:
                    return
                items = list(self._slot.items())
                self._slot.clear()
            for key, item in items:
                self._deliver(key, item)

    def _deliver(self, key: str, item: Any) -> None:
        try:
            if key == "map_odom":
                self._write_map_odom(*item)
            else:
                refused = self.refused
                self._write(item)
                if self.refused == refused:
                    self.published += 1
        except Exception as err:  # a failing output must not stop the runtime
            self.errors += 1
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.warning("%s: write failed (%d so far): %s", type(self).__name__,
                            self.errors, err)

    def close(self) -> None:
        t = self._thread
        if t is not None:
            with self._cond:
                self._stop = True
                self._cond.notify()
            t.join(self.close_timeout_s)
            self._thread = None
        self._close()

    # hooks
    def _open(self) -> None:
        """Acquire the output (writer thread not yet running)."""

    def _write(self, pose: PoseEstimate) -> None:
        raise NotImplementedError

    def _encode(self, pose: PoseEstimate) -> str | None:
        """The pose's JSON text, or ``None`` (refused, counted, logged) if not finite."""
        text = pose_json(pose)
        if text is None:
            self.refused += 1
            if self.refused in (1, 10, 100) or self.refused % 1000 == 0:
                log.warning("%s: refused a pose with a non-finite number (%d so far): %s",
                            type(self).__name__, self.refused, pose)
        return text

    def _write_map_odom(self, t_ns: int, map_odom: Pose2D) -> None:
        """Default: the transform is not part of this output."""

    def _close(self) -> None:
        """Release the output; idempotent."""

    def describe(self) -> dict[str, Any]:
        return {"plugin": type(self).__name__, "published": self.published,
                "dropped": self.dropped, "errors": self.errors, "refused": self.refused}


def _check_sources(sources: tuple[str, ...]) -> None:
    bad = [s for s in sources if s not in SOURCES]
    if bad:
        raise ConfigError(f"sink sources: unknown stream {bad[0]!r} (streams: "
                          f"{', '.join(SOURCES)})")


class JsonLinesSink(BackgroundSink):
    """One JSON object per line (:func:`pose_record`) to stdout (``path: "-"``) or a file.

    Example line::

        {"t_ns": 1234, "clock": "host_mono", "x": 1.2, "y": 0.4, "yaw": 0.1,
         "covariance": [...9 values...], "latency_ns": 8100000, "source": "cnn", "frame_seq": 17}
    """

    @dataclass(frozen=True)
    class Config:
        path: str = "-"
        #: append to an existing file (false: refuse to overwrite one).
        append: bool = True
        sources: tuple[str, ...] = SOURCES

    def __init__(self, config: Config, ctx: registry.DeviceContext | None = None) -> None:
        _check_sources(config.sources)
        super().__init__(config.sources)
        self.config = config
        self._fh: IO[str] | None = None

    def _open(self) -> None:
        if self.config.path == "-":
            self._fh = sys.stdout
            return
        p = Path(self.config.path)
        if p.exists() and not self.config.append:
            raise DeviceIOError(f"jsonl sink: {p} exists (set append: true to add to it)")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self._fh = p.open("a", encoding="utf-8")
        except OSError as err:
            raise DeviceIOError(f"jsonl sink: cannot open {p}: {err}") from err

    def _write(self, pose: PoseEstimate) -> None:
        assert self._fh is not None
        text = self._encode(pose)
        if text is None:
            return
        self._fh.write(text + "\n")
        self._fh.flush()

    def _close(self) -> None:
        if self._fh is not None and self._fh is not sys.stdout:
            self._fh.close()
        self._fh = None


class UdpSink(BackgroundSink):
    """One JSON datagram per pose (:func:`pose_record`) to ``host:port``."""

    @dataclass(frozen=True)
    class Config:
        host: str = "127.0.0.1"
        port: int = field(default=5600, metadata={"min": 1, "max": 65535})
        sources: tuple[str, ...] = SOURCES

    def __init__(self, config: Config, ctx: registry.DeviceContext | None = None) -> None:
        _check_sources(config.sources)
        super().__init__(config.sources)
        self.config = config
        self._sock: socket.socket | None = None
        self._addr: tuple[Any, ...] | None = None

    def _open(self) -> None:
        try:
            info = socket.getaddrinfo(self.config.host, self.config.port, type=socket.SOCK_DGRAM)
        except OSError as err:
            raise ConfigError(f"udp sink: cannot resolve {self.config.host!r}: {err}") from err
        family, _, _, _, addr = info[0]
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._addr = addr

    def _write(self, pose: PoseEstimate) -> None:
        assert self._sock is not None and self._addr is not None
        text = self._encode(pose)
        if text is None:
            return
        data = text.encode()
        try:
            self._sock.sendto(data, self._addr)
        except BlockingIOError:
            self.dropped += 1
        except ConnectionRefusedError:
            pass  # nobody listening (ICMP port unreachable from an earlier datagram)

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


ROS2_HINT = ("the ros2 sink needs rclpy, geometry_msgs and nav_msgs: on Linux x86-64 "
             "pip install 'youbotloc[ros2]' (the Jazzy wheels), or install ROS 2 "
             "(ros-<distro>-rclpy ros-<distro>-geometry-msgs ros-<distro>-nav-msgs, apt) and run "
             "'source /opt/ros/<distro>/setup.bash' before youbotloc")
#: what the sink publishes without TF (tf2_ros is not on PyPI)
TF_OFF = ("TF is off: tf2_ros is not importable (it is not on PyPI: apt install "
          "ros-<distro>-tf2-ros and source /opt/ros/<distro>/setup.bash for TF); the pose and "
          "odometry topics are published")
_ROS2_MODULES = ("rclpy", "rclpy.qos", "geometry_msgs.msg", "nav_msgs.msg",
                 "builtin_interfaces.msg")


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def covariance_6x6(cov3: tuple[float, ...], planar_var: float = 1e-6) -> list[float]:
    """The ROS 6x6 (x, y, z, roll, pitch, yaw) covariance from our 3x3 (x, y, yaw)."""
    out = [0.0] * 36
    idx = (0, 1, 5)
    for i, a in enumerate(idx):
        for j, b in enumerate(idx):
            out[a * 6 + b] = float(cov3[i * 3 + j])
    for k in (2, 3, 4):
        out[k * 6 + k] = planar_var
    return out


class Ros2Sink(BackgroundSink):
    """ROS 2: ``geometry_msgs/PoseWithCovarianceStamped``, ``nav_msgs/Odometry`` and TF.

    The primary stream (fused when fusion is on) goes to ``topic`` and, as
    ``nav_msgs/Odometry`` (``frame_id -> base_frame``, twist not estimated: zero), to
    ``odom_topic``; raw CNN poses go to ``raw_topic`` and accepted map fixes to
    ``geometric_topic`` (empty topics are not published). Poses with a non-finite number are
    refused and counted (``refused``), never published.
    ``tf`` picks the transform: ``map_odom`` (from the filter; without fusion it falls back to
    ``map_base_link``), ``map_base_link``, or ``none``. TF needs ``tf2_ros``, which is not on
    PyPI: without it the sink says once that TF is off and publishes the topics.

    Stamps: the host clock is mapped onto the ROS clock by age. A pose stamped on the
    context's host clock gets ``ros_now - (host_now - pose.t_ns)``, read when it is written;
    any other pose (another clock) gets ``ros_now - latency_ns``. So a stamp is the capture
    time of the pose's frame on the ROS clock (system time, or ``/clock`` with sim time).

    The sink uses the context's ROS 2 node of the same ``node_name`` (shared with the ros2
    sources) and its executor, which delivers the publishers' QoS events: a subscriber whose
    QoS this publisher cannot serve is named in one warning (:class:`QosWatch`).
    rclpy is imported only when this sink opens.
    """

    @dataclass(frozen=True)
    class Config:
        node_name: str = field(default="youbotloc", metadata={"min_len": 1})
        topic: str = field(default="youbotloc/pose", metadata={"min_len": 1})
        raw_topic: str = "youbotloc/pose_raw"
        #: accepted map fixes (``source: geometric``), each with its own covariance, e.g.
        #: ``youbotloc/pose_geometric`` ("", the default: not published; they still reach the
        #: filter and so the primary topic)
        geometric_topic: str = ""
        #: nav_msgs/Odometry of the primary stream ("": not published)
        odom_topic: str = "youbotloc/odometry"
        frame_id: str = field(default="map", metadata={"min_len": 1})
        odom_frame: str = field(default="odom", metadata={"min_len": 1})
        base_frame: str = field(default="base_link", metadata={"min_len": 1})
        tf: Literal["map_odom", "map_base_link", "none"] = "map_odom"
        #: reliability the publishers offer (best_effort: reliable subscribers get nothing)
        qos: Literal["reliable", "best_effort"] = "reliable"
        qos_depth: int = field(default=10, metadata={"min": 1, "max": 1000})
        #: at open, wait up to this long until every topic has a subscriber (0: don't): for
        #: runs in virtual time or replays, which would publish before discovery is done
        wait_subscribers_s: float = field(default=0.0, metadata={"min": 0.0, "max": 600.0})

    @classmethod
    def check_available(cls) -> str | None:
        reason = ros_unavailable(*_ROS2_MODULES)
        return f"{reason} ({ROS2_HINT})" if reason else None

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        """TF is configured but cannot be published here (tf2_ros is missing): a warning.
        Bad params and a missing rclpy are the runtime's sink checks."""
        try:
            config = registry.plugin_config(cls, spec.params, cfg.source, (kind, "params"))
        except YoubotlocError:
            return []
        if config.tf == "none" or cls.check_available() is not None:
            return []
        if not ros_unavailable("tf2_ros"):
            return []
        return [Check(f"sink ros2 ({kind}) TF", "warn", TF_OFF,
                      "install what is named above for TF, or set tf: none")]

    def __init__(self, config: Config, ctx: registry.DeviceContext | None = None) -> None:
        super().__init__(SOURCES)
        self.config = config
        self._clock: Clock | None = ctx.clock if ctx is not None else None
        self._ros = shared_node(ctx, config.node_name)
        self._node: Any = None
        self._pubs: list[Any] = []
        self._pub: Any = None
        self._raw_pub: Any = None
        self._geo_pub: Any = None
        self._odom_pub: Any = None
        self._tf: Any = None
        self.watches: list[QosWatch] = []
        self._warned_tf = False

    def _open(self) -> None:
        try:
            _, _, gmsg, nmsg, time_msg = import_ros(*_ROS2_MODULES)
        except PluginError as err:
            raise PluginError(f"{ROS2_HINT} ({err})") from err
        self._gmsg, self._nmsg, self._time_cls = gmsg, nmsg, time_msg.Time
        self._ros.open()
        try:
            self._node = self._ros.node
            c = self.config
            qos = qos_profile(c.qos_depth, c.qos)
            self._pub = self._publisher(gmsg.PoseWithCovarianceStamped, c.topic, qos)
            if c.raw_topic and self.primary_source != "cnn":
                self._raw_pub = self._publisher(gmsg.PoseWithCovarianceStamped, c.raw_topic, qos)
            if c.geometric_topic and "geometric" in self.sources:
                self._geo_pub = self._publisher(gmsg.PoseWithCovarianceStamped,
                                                c.geometric_topic, qos)
            if c.odom_topic:
                self._odom_pub = self._publisher(nmsg.Odometry, c.odom_topic, qos)
            self._tf = None
            if c.tf != "none":
                try:
                    tf2_ros = importlib.import_module("tf2_ros")
                except ImportError:
                    log.warning("ros2 sink: %s", TF_OFF)
                else:
                    self._tf = tf2_ros.TransformBroadcaster(self._node)
        except Exception:
            self._close()
            raise
        log.info("ros2 sink: publishing on %s", ", ".join(self.topics()))
        if self.config.wait_subscribers_s > 0:
            self._wait_subscribers(self.config.wait_subscribers_s)

    def _wait_subscribers(self, timeout_s: float) -> None:
        t0 = time.monotonic()
        while min(self.subscribers().values()) < 1:
            if time.monotonic() - t0 >= timeout_s:
                missing = [t for t, n in self.subscribers().items() if n < 1]
                log.warning("ros2 sink: no subscriber on %s after %.1f s; publishing anyway",
                            ", ".join(missing), timeout_s)
                return
            time.sleep(0.02)
        log.info("ros2 sink: every topic has a subscriber after %.2f s", time.monotonic() - t0)

    def _publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        watch = QosWatch("ros2 sink", topic, "publisher", self.config.qos)
        pub = self._ros.publisher(msg_type, topic, qos, watch)
        self.watches.append(watch)
        self._pubs.append(pub)
        return pub

    def topics(self) -> list[str]:
        """The topics this sink publishes on (after ``open()``)."""
        return [w.topic for w in self.watches]

    def subscribers(self) -> dict[str, int]:
        """How many subscriptions each topic's publisher is matched with now."""
        return {w.topic: int(p.get_subscription_count()) for w, p in zip(self.watches,
                                                                        self._pubs)}

    def _stamp(self, t_ns: int, clock_name: str, latency_ns: int) -> Any:
        ros_now = self._node.get_clock().now().nanoseconds
        if self._clock is not None and clock_name == self._clock.name:
            age = max(0, self._clock.now_ns() - t_ns)
        else:
            age = max(0, latency_ns)
        t = ros_now - age
        return self._time_cls(sec=int(t // 1_000_000_000), nanosec=int(t % 1_000_000_000))

    def _write(self, pose: PoseEstimate) -> None:
        if self._encode(pose) is None:  # a non-finite number: refused and counted
            return
        g = self._gmsg
        msg = g.PoseWithCovarianceStamped()
        msg.header.stamp = self._stamp(pose.t_ns, pose.clock, pose.latency_ns)
        msg.header.frame_id = self.config.frame_id
        msg.pose.pose.position.x = float(pose.x)
        msg.pose.pose.position.y = float(pose.y)
        msg.pose.pose.position.z = 0.0
        qx, qy, qz, qw = _yaw_quaternion(pose.yaw)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        msg.pose.covariance = covariance_6x6(pose.covariance)
        if pose.source == self.primary_source:
            self._pub.publish(msg)
            if self._odom_pub is not None:
                odom = self._nmsg.Odometry()
                odom.header = msg.header
                odom.child_frame_id = self.config.base_frame
                odom.pose = msg.pose
                self._odom_pub.publish(odom)
            tf_mode = self.config.tf
            if tf_mode == "map_base_link" or (tf_mode == "map_odom" and pose.source == "cnn"):
                if tf_mode == "map_odom" and not self._warned_tf and self._tf is not None:
                    log.warning("ros2 sink: tf map_odom needs fusion; publishing map -> %s",
                                self.config.base_frame)
                    self._warned_tf = True
                self._send_tf(msg.header.stamp, self.config.base_frame,
                              Pose2D(pose.x, pose.y, pose.yaw))
        elif pose.source == "geometric":
            if self._geo_pub is not None:
                self._geo_pub.publish(msg)
        elif self._raw_pub is not None:
            self._raw_pub.publish(msg)

    def _write_map_odom(self, t_ns: int, map_odom: Pose2D) -> None:
        if self._tf is None or self.config.tf != "map_odom":
            return
        clock_name = self._clock.name if self._clock is not None else ""
        self._send_tf(self._stamp(t_ns, clock_name, 0), self.config.odom_frame, map_odom)

    def _send_tf(self, stamp: Any, child: str, p: Pose2D) -> None:
        if self._tf is None:
            return
        t = self._gmsg.TransformStamped()
        t.header.stamp = stamp
        t.header.frame_id = self.config.frame_id
        t.child_frame_id = child
        t.transform.translation.x = float(p.x)
        t.transform.translation.y = float(p.y)
        t.transform.translation.z = 0.0
        qx, qy, qz, qw = _yaw_quaternion(p.yaw)
        r = t.transform.rotation
        r.x, r.y, r.z, r.w = qx, qy, qz, qw
        self._tf.sendTransform(t)

    def _close(self) -> None:
        if self._node is None:
            return
        node, self._node = self._node, None
        for pub in self._pubs:
            node.destroy_publisher(pub)
        self._pubs.clear()
        self.watches.clear()
        self._pub = self._raw_pub = self._geo_pub = self._odom_pub = self._tf = None
        self._ros.close()

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        out.update(tf=self._tf is not None,
                   incompatible_qos=sum(w.incompatible for w in self.watches))
        return out
