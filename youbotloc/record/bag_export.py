"""A session as a ROS 2 bag with MCAP storage (``youbotloc bag export``): the topics and
stamps are in :mod:`youbotloc.record.bag`, which reads bags back."""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from youbotloc.errors import SessionError
from youbotloc.record.bag import (
    GROUND_TRUTH_TOPIC,
    IMAGE_TOPIC,
    JOINTS_TOPIC,
    ODOM_TOPIC,
    RAW_IMAGE_TOPIC,
    require_bag,
    typestore,
)
from youbotloc.record.session import Session
from youbotloc.types import ARM_JOINTS

log = logging.getLogger(__name__)


def _stamp(ts: Any, t_ns: int) -> Any:
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000),
                                                   nanosec=int(t_ns % 1_000_000_000))


def _header(ts: Any, t_ns: int, frame_id: str) -> Any:
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, t_ns), frame_id=frame_id)


def _odometry_msg(ts: Any, t_ns: int, frame_id: str, child: str, x: float, y: float,
                  yaw: float, vx: float = 0.0, vy: float = 0.0, wz: float = 0.0) -> Any:
    T = ts.types
    cov = np.zeros(36, dtype=np.float64)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                      w=math.cos(yaw / 2)))
    twist = T["geometry_msgs/msg/Twist"](
        linear=T["geometry_msgs/msg/Vector3"](x=float(vx), y=float(vy), z=0.0),
        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(wz)))
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, t_ns, frame_id), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy()))


@dataclass(frozen=True)
class ExportSummary:
    out: Path
    messages: dict[str, int]


def _local_times(sess: Session, t: np.ndarray, clock: str, t_local: np.ndarray | None
                 ) -> np.ndarray:
    fclock = str(sess.frames["clock"][0]) if sess.frames["clock"].size else "host_mono"
    if clock == fclock or t.size == 0:
        return t
    model = sess.clock_model()
    if model is not None:
        return np.asarray(model.to_local_array(t), dtype=np.int64)
    if t_local is not None and np.all(t_local >= 0):
        return t_local
    log.warning("%s: no clock measurements; %s stamps exported uncorrected", sess.path, clock)
    return t


class _Event(NamedTuple):
    """One message to write: its time (local clock), its order among messages of the same
    time (image, odom, joints, gt), its kind and its row in that table."""

    t_ns: int
    order: int
    kind: str
    row: int


def export_session(session: str | Path, out: str | Path, *, raw: bool = False,
                   overwrite: bool = False) -> ExportSummary:
    """Write a session as a ROS 2 bag with MCAP storage.

    Args:
        session: the session folder.
        out: ``FILE.mcap`` (one file) or a folder name (a rosbag2 bag).
        raw: ``sensor_msgs/Image`` (bgr8, decoded) instead of ``CompressedImage``.
        overwrite: replace an existing ``out``.
    """
    require_bag("bag export")
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin

    sess = Session.open(session)
    out = Path(out)
    if out.exists():
        if not overwrite:
            raise SessionError(f"{out}: already exists (choose another --out or --overwrite)")
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    if not sess.finished:
        log.warning("session %s is unfinished; exporting what was written", sess.path)
    ts = typestore()
    single = out.suffix == ".mcap"
    bagdir = Path(tempfile.mkdtemp(prefix=".export-", dir=out.parent or ".")) / "bag" \
        if single else out
    counts: dict[str, int] = {}
    events = _events(sess)
    has_gt = sess.ground_truth is not None
    try:
        with Writer(bagdir, version=8, storage_plugin=StoragePlugin.MCAP) as w:
            conns = _connections(w, ts, raw, has_gt)
            for ev in events:
                msg, mtype = _message(sess, ts, ev, raw)
                w.write(conns[ev.kind], ev.t_ns, ts.serialize_cdr(msg, mtype))
                counts[ev.kind] = counts.get(ev.kind, 0) + 1
        if single:
            mcaps = sorted(bagdir.glob("*.mcap"))
            if len(mcaps) != 1:
                raise SessionError(f"{bagdir}: expected one .mcap file, found {len(mcaps)}")
            os.replace(mcaps[0], out)
    finally:
        if single:
            shutil.rmtree(bagdir.parent, ignore_errors=True)
    return ExportSummary(out, counts)


def _events(sess: Session) -> list[_Event]:
    """Every message of the session in time order, on the local clock (remote stamps mapped
    through the session's clock model)."""
    events = [_Event(int(t), 0, "image", i) for i, t in enumerate(sess.frames["t_ns"])]
    b = sess.base
    tb = _local_times(sess, b["t_ns"], str(b["clock"][0]) if b["clock"].size else "",
                      b["t_local_ns"])
    events += [_Event(int(t), 1, "odom", i) for i, t in enumerate(tb)]
    j = sess.joints
    tj = _local_times(sess, j["t_ns"], str(j["clock"][0]) if j["clock"].size else "",
                      j["t_local_ns"])
    events += [_Event(int(t), 2, "joints", i) for i, t in enumerate(tj)]
    g = sess.ground_truth
    if g is not None:
        tg = _local_times(sess, g["t_ns"], str(g["clock"][0]) if g["clock"].size else "", None)
        events += [_Event(int(t), 3, "gt", i) for i, t in enumerate(tg)]
    return sorted(events)


def _connections(w: Any, ts: Any, raw: bool, has_gt: bool) -> dict[str, Any]:
    """The bag's topics, by event kind."""
    img_type = "sensor_msgs/msg/Image" if raw else "sensor_msgs/msg/CompressedImage"
    conns = {
        "image": w.add_connection(RAW_IMAGE_TOPIC if raw else IMAGE_TOPIC, img_type,
                                  typestore=ts),
        "odom": w.add_connection(ODOM_TOPIC, "nav_msgs/msg/Odometry", typestore=ts),
        "joints": w.add_connection(JOINTS_TOPIC, "sensor_msgs/msg/JointState", typestore=ts),
    }
    if has_gt:
        conns["gt"] = w.add_connection(GROUND_TRUTH_TOPIC, "nav_msgs/msg/Odometry",
                                       typestore=ts)
    return conns


def _message(sess: Session, ts: Any, ev: _Event, raw: bool) -> tuple[Any, str]:
    """The message of one event and its type."""
    t, i, T = ev.t_ns, ev.row, ts.types
    if ev.kind == "image":
        return _image_message(sess, ts, t, i, raw)
    if ev.kind == "odom":
        b = sess.base
        return (_odometry_msg(ts, t, "odom", "base_footprint", b["x"][i], b["y"][i], b["yaw"][i],
                              b["vx"][i], b["vy"][i], b["wz"][i]), "nav_msgs/msg/Odometry")
    if ev.kind == "joints":
        j = sess.joints
        return (T["sensor_msgs/msg/JointState"](
            header=_header(ts, t, ""), name=list(ARM_JOINTS),
            position=np.array([j[f"q{k}"][i] for k in range(1, 6)]),
            velocity=np.array([j[f"v{k}"][i] for k in range(1, 6)]),
            effort=np.zeros(0)), "sensor_msgs/msg/JointState")
    g = sess.ground_truth
    assert g is not None
    return (_odometry_msg(ts, t, "world", "base_footprint", g["x"][i], g["y"][i], g["yaw"][i]),
            "nav_msgs/msg/Odometry")


def _image_message(sess: Session, ts: Any, t: int, i: int, raw: bool) -> tuple[Any, str]:
    """Frame ``i`` as it is stored (``CompressedImage``), or decoded (``Image``, bgr8)."""
    T = ts.types
    path = sess.frame_path(i)
    data = path.read_bytes()
    if not raw:
        return (T["sensor_msgs/msg/CompressedImage"](
            header=_header(ts, t, "camera_optical_frame"),
            format="png" if path.suffix == ".png" else "jpeg",
            data=np.frombuffer(data, dtype=np.uint8)), "sensor_msgs/msg/CompressedImage")
    import cv2
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise SessionError(f"{path}: cannot decode image")
    h, wd = img.shape[:2]
    return (T["sensor_msgs/msg/Image"](
        header=_header(ts, t, "camera_optical_frame"), height=h, width=wd, encoding="bgr8",
        is_bigendian=0, step=wd * 3, data=np.ascontiguousarray(img).reshape(-1)),
        "sensor_msgs/msg/Image")
