"""Sessions to and from ROS bags (``rosbags``: no ROS installation needed).

Export (:func:`youbotloc.record.bag_export.export_session`) writes a ROS 2 bag with MCAP storage
and standard messages:

=================  ===================================  ====================================
topic              type                                 stamp (header and bag time)
=================  ===================================  ====================================
/camera/image/compressed  sensor_msgs/msg/CompressedImage  frame capture time (host_mono)
  (or /camera/image        sensor_msgs/msg/Image, ``raw``)
/odom              nav_msgs/msg/Odometry                corrected local time of the read
/joint_states      sensor_msgs/msg/JointState           corrected local time
/ground_truth      nav_msgs/msg/Odometry (if recorded)  its stamp on host_mono
=================  ===================================  ====================================

``--out FILE.mcap`` gives one MCAP file (``ros2 bag info FILE.mcap``, Foxglove); any other name a
rosbag2 folder (``metadata.yaml`` + ``.mcap``).

Import (:func:`import_bag`) reads a ROS 1 ``.bag`` or a ROS 2 bag (folder, ``.mcap``, ``.db3``)
with an image topic and an odometry topic (and optionally a label topic) into a session folder,
every stamp on the bag's header clock (named ``bag``).

rosbags and mcap are the ``bag`` extra (``pip install 'youbotloc[bag]'``): the Jetson runtime
installs without them, and each entry point here says so in one line (:func:`require_bag`)
before it touches a file.
"""

from __future__ import annotations

import contextlib
import logging
import math
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc import __version__
from youbotloc.clock import utc_now_iso
from youbotloc.errors import SessionError
from youbotloc.extras import require
from youbotloc.images import encode_image
from youbotloc.record import session as fmt
from youbotloc.writers import CsvAppender, FileSystem, JsonlAppender, write_json_atomic

log = logging.getLogger(__name__)

IMAGE_TOPIC = "/camera/image/compressed"
RAW_IMAGE_TOPIC = "/camera/image"
ODOM_TOPIC = "/odom"
JOINTS_TOPIC = "/joint_states"
GROUND_TRUTH_TOPIC = "/ground_truth"
BAG_CLOCK = "bag"


def require_bag(what: str) -> None:
    """Raise :class:`PluginError` naming the ``bag`` extra unless rosbags and mcap import."""
    require(["rosbags", "mcap"], what)


def typestore() -> Any:
    """The ROS 2 message types (Humble's, which Jazzy's standard messages match)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_HUMBLE)


def iter_messages(path: str | Path,
                  topics: Sequence[str]) -> Iterator[tuple[int, str, Any, str]]:
    """``(bag time ns, topic, message, msgtype)`` for ``topics`` of a ROS 1 or ROS 2 bag, in time
    order. A bare ``.mcap`` file is read with the ``mcap`` reader, its CDR messages decoded by
    the rosbags typestore (types the file's schemas define are registered from them)."""
    require_bag("reading a bag")
    p = _bag_path(path)
    if p.is_file() and p.suffix == ".mcap":
        yield from _mcap_messages(p, topics)
        return
    from rosbags.highlevel import AnyReader
    try:
        reader = AnyReader([p], default_typestore=typestore())
        reader.open()
    except Exception as err:
        raise SessionError(f"{path}: cannot read bag: {err}") from err
    try:
        known = {c.topic: c.msgtype for c in reader.connections}
        _check_topics(path, topics, known)
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, t_ns, raw in reader.messages(connections=conns):
            yield int(t_ns), conn.topic, reader.deserialize(raw, conn.msgtype), conn.msgtype
    finally:
        reader.close()


def _bag_path(path: str | Path) -> Path:
    p = Path(path)
    if not p.exists():
        raise SessionError(f"{p}: no such bag")
    if p.is_file() and p.suffix == ".db3":
        raise SessionError(f"{p}: open a .db3 bag through its folder (with metadata.yaml)")
    return p


def _check_topics(path: str | Path, topics: Sequence[str], known: dict[str, str]) -> None:
    missing = [t for t in topics if t not in known]
    if missing:
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(known.items())) or "none"
        raise SessionError(f"{path}: no topic {', '.join(missing)} (topics: {listing})")


def _ros2msg_types(name: str, text: str) -> dict[str, Any]:
    """Type definitions from an MCAP ``ros2msg`` schema: the message, then its dependencies,
    each after a line of ``=`` and a ``MSG: pkg/Name`` line."""
    import re

    from rosbags.typesys import get_types_from_msg

    def full(n: str) -> str:
        parts = n.split("/")
        return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else n

    out: dict[str, Any] = {}
    for i, part in enumerate(re.split(r"^=+\s*$", text, flags=re.M)):
        body = part.strip("\n")
        if i:
            first, _, body = body.partition("\n")
            if not first.startswith("MSG: "):
                continue
            tname = full(first[5:].strip())
        else:
            tname = full(name)
        out.update(get_types_from_msg(body, tname))
    return out


class _McapFile:
    """A bare MCAP file opened with the ``mcap`` reader: channels, schemas and counts (from its
    summary, or from a scan when a killed writer left none)."""

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader
        self.path = path
        self._f = open(path, "rb")
        try:
            self.reader = make_reader(self._f)
            summ = None
            with contextlib.suppress(Exception):
                summ = self.reader.get_summary()
            if summ is not None and summ.statistics is not None:
                self.channels = dict(summ.channels)
                self.schemas = dict(summ.schemas)
                self.counts = dict(summ.statistics.channel_message_counts)
                self.scanned = False
            else:
                self._scan()
        except SessionError:
            self._f.close()
            raise
        except Exception as err:  # the mcap package raises several kinds for bad bytes
            self._f.close()
            raise SessionError(f"{path}: not a readable MCAP file: {type(err).__name__}: "
                               f"{err}") from err

    def _scan(self) -> None:
        from mcap.reader import make_reader
        self.channels, self.schemas, self.counts = {}, {}, {}
        self.scanned = True
        self._f.seek(0)
        try:
            for schema, ch, _msg in make_reader(self._f).iter_messages():
                self.counts[ch.id] = self.counts.get(ch.id, 0) + 1
                self.channels[ch.id] = ch
                if schema is not None:
                    self.schemas[schema.id] = schema
        except Exception as err:
            if not self.counts:
                raise SessionError(f"{self.path}: not a readable MCAP file (empty or truncated? "
                                   f"the writer may have been killed): {type(err).__name__}: "
                                   f"{err}") from err
            log.warning("%s: MCAP file ends early (%s); using what was read", self.path, err)
        self._f.seek(0)

    def msgtype(self, ch: Any) -> str:
        schema = self.schemas.get(ch.schema_id)
        return schema.name if schema is not None else ""

    def topics(self) -> dict[str, str]:
        return {ch.topic: self.msgtype(ch) for ch in self.channels.values()}

    def close(self) -> None:
        self._f.close()


def _mcap_messages(path: Path, topics: Sequence[str]) -> Iterator[tuple[int, str, Any, str]]:
    from mcap.reader import make_reader
    ts = typestore()
    mf = _McapFile(path)
    try:
        _check_topics(path, topics, mf.topics())
        for ch in mf.channels.values():
            schema = mf.schemas.get(ch.schema_id)
            if ch.topic not in topics:
                continue
            if ch.message_encoding != "cdr":
                raise SessionError(f"{path}: topic {ch.topic} is {ch.message_encoding!r}, not "
                                   "ROS 2 CDR")
            if schema is not None and schema.name not in ts.types:
                if schema.encoding != "ros2msg":
                    raise SessionError(f"{path}: topic {ch.topic}: unknown type {schema.name} "
                                       f"with a {schema.encoding!r} schema")
                try:
                    ts.register(_ros2msg_types(schema.name, schema.data.decode()))
                except Exception as err:
                    raise SessionError(f"{path}: topic {ch.topic}: cannot use the schema of "
                                       f"{schema.name}: {err}") from err
        mf._f.seek(0)
        it = make_reader(mf._f).iter_messages(topics=list(topics), log_time_order=True)
        while True:
            try:
                schema, ch, msg = next(it)
            except StopIteration:
                return
            except Exception as err:
                if mf.scanned:
                    return  # the scan already warned that the file ends early
                raise SessionError(f"{path}: MCAP file unreadable past a point: {err}") from err
            mtype = mf.msgtype(ch)
            try:
                decoded = ts.deserialize_cdr(msg.data, mtype)
            except Exception as err:
                raise SessionError(f"{path}: a {mtype} message on {ch.topic} does not decode: "
                                   f"{err}") from err
            yield int(msg.log_time), ch.topic, decoded, mtype
    finally:
        mf.close()


def _msg_stamp(msg: Any) -> int:
    h = getattr(msg, "header", None)
    if h is None:
        return 0
    s = h.stamp
    return int(s.sec) * 1_000_000_000 + int(getattr(s, "nanosec", getattr(s, "nsec", 0)))


def pose_of(msg: Any, msgtype: str) -> tuple[int, float, float, float] | None:
    """``(header stamp ns, x, y, yaw)`` of a pose-carrying message, else ``None``."""
    name = msgtype.split("/")[-1]
    if name == "Odometry" or name == "PoseWithCovarianceStamped":
        pose = msg.pose.pose
    elif name == "PoseStamped":
        pose = msg.pose
    elif name == "TransformStamped":
        tr = msg.transform
        q = tr.rotation
        return (_msg_stamp(msg), float(tr.translation.x), float(tr.translation.y),
                _yaw(q.x, q.y, q.z, q.w))
    else:
        return None
    q = pose.orientation
    return _msg_stamp(msg), float(pose.position.x), float(pose.position.y), \
        _yaw(q.x, q.y, q.z, q.w)


def _yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _image_bytes(msg: Any, msgtype: str) -> tuple[bytes, str, int, int]:
    """Encoded image bytes, extension, width, height of an image message."""
    import cv2
    if msgtype.endswith("CompressedImage"):
        data = bytes(msg.data)
        fmt_ = str(msg.format).lower()
        ext = "png" if "png" in fmt_ else "jpg"
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise SessionError(f"compressed image ({msg.format}) cannot be decoded")
        if "jpeg" in fmt_ or "jpg" in fmt_ or "png" in fmt_:
            if "rgb" in fmt_ and "bgr" not in fmt_:  # e.g. "rgb8; jpeg compressed bgr8"
                pass
            return data, ext, img.shape[1], img.shape[0]
        return encode_image(img, "jpeg", 95), "jpg", img.shape[1], img.shape[0]
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding).lower()
    buf = np.asarray(msg.data, dtype=np.uint8)
    chans = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1}
    if enc not in chans:
        raise SessionError(f"image encoding {msg.encoding!r} not supported (bgr8, rgb8, bgra8, "
                           "rgba8, mono8)")
    c = chans[enc]
    step = int(msg.step) or w * c
    img = buf.reshape(h, step)[:, : w * c].reshape(h, w, c)
    conv = {"rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR,
            "rgba8": cv2.COLOR_RGBA2BGR, "mono8": cv2.COLOR_GRAY2BGR}.get(enc)
    if conv is not None:
        img = cv2.cvtColor(img, conv)
    return encode_image(img, "jpeg", 95), "jpg", w, h


@dataclass(frozen=True)
class ImportSummary:
    out: Path
    frames: int
    odometry: int
    labels: int


def import_bag(bag: str | Path, out: str | Path, *, image_topic: str, odom_topic: str,
               label_topic: str | None = None,
               arm_q: Sequence[float] | None = None,
               camera_mount: dict[str, Any] | None = None) -> ImportSummary:
    """Convert a bag into a session folder (stamps on the bag's header clock, named ``bag``).

    Args:
        bag: ROS 1 ``.bag``, ROS 2 bag folder, or ``.mcap`` file.
        out: the new session folder (refused if it exists and is not empty).
        image_topic: ``sensor_msgs/Image`` or ``CompressedImage``.
        odom_topic: ``nav_msgs/Odometry`` (or a pose topic): becomes ``base.csv``.
        label_topic: a pose topic (ZED visual odometry, motion capture): ``ground_truth.csv``.
        arm_q: the arm pose during the recording (rad), for moving labels to the camera.
        camera_mount: ``{"xyz": [...], "rpy": [...]}`` of the camera on the gripper.
    """
    require_bag("bag import")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SessionError(f"{out}: already exists; refusing to overwrite a session")
    topics = [image_topic, odom_topic] + ([label_topic] if label_topic else [])
    if len(set(topics)) != len(topics):
        raise SessionError("image, odometry and label topics must differ")
    existed = out.exists()
    try:
        return _import_into(Path(bag), out, topics, image_topic=image_topic,
                            label_topic=label_topic, odom_topic=odom_topic, arm_q=arm_q,
                            camera_mount=camera_mount)
    except BaseException:
        # nothing half-written: remove what this import made
        if existed:
            for child in out.iterdir():
                shutil.rmtree(child) if child.is_dir() else child.unlink()
        else:
            shutil.rmtree(out, ignore_errors=True)
        raise


def _import_into(bag: Path, out: Path, topics: list[str], *, image_topic: str,
                 odom_topic: str, label_topic: str | None, arm_q: Sequence[float] | None,
                 camera_mount: dict[str, Any] | None) -> ImportSummary:
    out.mkdir(parents=True, exist_ok=True)
    (out / fmt.FRAMES_DIR).mkdir()
    (out / fmt.MARKER_FILE).write_text(f"importing {bag}\n")
    fs = FileSystem()
    frames = CsvAppender(fs, out / fmt.FRAMES_FILE, fmt.FRAME_COLUMNS)
    base = CsvAppender(fs, out / fmt.BASE_FILE, fmt.BASE_COLUMNS)
    CsvAppender(fs, out / fmt.JOINTS_FILE, fmt.JOINT_COLUMNS).close()
    gt = CsvAppender(fs, out / fmt.GROUND_TRUTH_FILE, fmt.GROUND_TRUTH_COLUMNS) \
        if label_topic else None
    events = JsonlAppender(fs, out / fmt.EVENTS_FILE)
    n_img = n_odo = n_lab = 0
    rejected: dict[str, int] = {}  # non-finite or absurd poses, per topic
    size: tuple[int, int] | None = None
    t_first = t_last = None
    meta: dict[str, Any] = {
        "format": fmt.FORMAT, "version": fmt.VERSION, "name": out.name, "state": "importing",
        "source": {"bag": str(Path(bag).resolve()), "image_topic": image_topic,
                   "odom_topic": odom_topic, "label_topic": label_topic},
        "software": {"youbotloc": __version__},
        "arm": {"q": None if arm_q is None else [float(v) for v in arm_q],
                "q_at": "given at import"},
        "camera_mount": camera_mount or {"xyz": [0.0, 0.0, 0.10], "rpy": [0.0, 0.0, 0.0]},
    }
    try:
        for t_bag, topic, msg, mtype in iter_messages(bag, topics):
            stamp = _msg_stamp(msg) or t_bag
            t_first = stamp if t_first is None else min(t_first, stamp)
            t_last = stamp if t_last is None else max(t_last, stamp)
            if topic == image_topic:
                if not mtype.endswith("Image"):
                    raise SessionError(f"{bag}: {image_topic} is {mtype}, not an image")
                data, ext, w, h = _image_bytes(msg, mtype)
                size = size or (w, h)
                name = f"{fmt.FRAMES_DIR}/{n_img:06d}.{ext}"
                fs.write_file(out / name, data)
                frames.write([name, stamp, BAG_CLOCK, n_img, "bag", 0, n_img + 1, 0, 0, 0, w, h])
                n_img += 1
                continue
            p = pose_of(msg, mtype)
            if p is None:
                raise SessionError(f"{bag}: {mtype} is not a pose message")
            _, x, y, yaw = p
            if not all(math.isfinite(v) and abs(v) < 1e6 for v in (x, y, yaw)):
                rejected[topic] = rejected.get(topic, 0) + 1
                continue
            if gt is not None and topic == label_topic:
                gt.write([stamp, BAG_CLOCK, f"{x:.9g}", f"{y:.9g}", f"{yaw:.9g}"])
                n_lab += 1
            else:
                tw = getattr(getattr(msg, "twist", None), "twist", None)
                vx = float(tw.linear.x) if tw is not None else 0.0
                vy = float(tw.linear.y) if tw is not None else 0.0
                wz = float(tw.angular.z) if tw is not None else 0.0
                base.write([stamp, BAG_CLOCK, stamp, t_bag, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                            0, 0, 0, 0, f"{x:.9g}", f"{y:.9g}", f"{yaw:.9g}", vx, vy, wz])
                n_odo += 1
    finally:
        for a in (frames, base, gt, events):
            if a is not None:
                a.close()
    if n_img == 0:
        raise SessionError(f"{bag}: no images on {image_topic}")
    for topic, n in rejected.items():
        log.warning("%s: %d poses on %s were not finite or absurd (|v| >= 1e6); skipped",
                    bag, n, topic)
    meta.update(state="finished", counts={"frames": n_img, "base_samples": n_odo,
                                          "ground_truth_samples": n_lab,
                                          "rejected_poses": rejected},
                camera={"mode": "bag", "eye": "left", "width": size[0] if size else None,
                        "height": size[1] if size else None},
                start={"host_mono_ns": t_first, "clock": BAG_CLOCK},
                end={"host_mono_ns": t_last, "clock": BAG_CLOCK},
                imported_utc=utc_now_iso())
    write_json_atomic(out / fmt.META_FILE, meta)
    (out / fmt.MARKER_FILE).unlink()
    return ImportSummary(out, n_img, n_odo, n_lab)



def list_topics(path: str | Path) -> list[tuple[str, str, int]]:
    """``(topic, msgtype, message count)`` of every topic in a bag."""
    require_bag("reading a bag")
    p = _bag_path(path)
    if p.is_file() and p.suffix == ".mcap":
        mf = _McapFile(p)
        try:
            return sorted((ch.topic, mf.msgtype(ch), int(mf.counts.get(cid, 0)))
                          for cid, ch in mf.channels.items())
        finally:
            mf.close()
    from rosbags.highlevel import AnyReader
    try:
        with AnyReader([p], default_typestore=typestore()) as r:
            return sorted((c.topic, c.msgtype, int(c.msgcount)) for c in r.connections)
    except Exception as err:
        raise SessionError(f"{path}: cannot read bag: {err}") from err
