"""A session as a ROS 2 bag with MCAP storage (``youbotloc bag export``): the topics and
stamps are in :mod:`youbotloc.record.bag`, which reads bags back.

With a map (``--map``) and/or the poses of a run over the session (``--poses``, the JSON lines
of ``run --jsonl``), the export adds the Foxglove views' topics (:mod:`youbotloc.views`, the
same topics and schemas as a live run): the map's scene, the session's ground truth as
``/pose/truth``, each pose path (``/pose/cnn``, ``/pose/fix``, ``/pose/fused`` with trails),
``/tf`` and ``/eval/error`` against the truth. In a one-file export they join the bag's MCAP
file (protobuf and JSON channels beside the ROS 2 CDR ones); in a rosbag2 folder they are a
second file, ``views.mcap``, that the folder's ``metadata.yaml`` does not list.
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from youbotloc.errors import SessionError
from youbotloc.files import read_log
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
from youbotloc.types import ARM_JOINTS, Pose2D, PoseEstimate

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


@dataclass(frozen=True)
class SessionTrack:
    """What a session gives its views: the ground truth on the frames' clock (``(t_ns,
    pose)``, finite only), the run's poses within its time (:func:`read_poses`), and where the
    session starts (ns, the frames' clock)."""

    truth: list[tuple[int, Pose2D]]
    poses: list[PoseEstimate]
    start_ns: int


#: writes a session's views to an MCAP file and returns the messages sent per topic (the views
#: package's :func:`youbotloc.views.writer.write_track`, bound to a map and settings by the CLI)
ViewsWriter = Callable[[Path, SessionTrack], dict[str, int]]


def export_session(session: str | Path, out: str | Path, *, raw: bool = False,
                   overwrite: bool = False, poses: Sequence[PoseEstimate] | None = None,
                   views: ViewsWriter | None = None) -> ExportSummary:
    """Write a session as a ROS 2 bag with MCAP storage.

    Args:
        session: the session folder.
        out: ``FILE.mcap`` (one file) or a folder name (a rosbag2 bag).
        raw: ``sensor_msgs/Image`` (bgr8, decoded) instead of ``CompressedImage``.
        overwrite: replace an existing ``out``.
        poses: the poses of a run over this session (:func:`read_poses`), for ``views``.
        views: adds the views' topics (the module's docstring): called with the views file
            and the session's :class:`SessionTrack`. The recorder's layer does not know the
            views: the caller (the CLI) hands the writer in, its SDK checked before.
    """
    require_bag("bag export")
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin

    sess = Session.open(session)
    track = _track(sess, poses or []) if views is not None else None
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
        views_file = (bagdir.parent / "views.mcap" if single else out / "views.mcap")
        if views is not None and track is not None:
            sent = views(views_file, track)
            counts.update({f"views {k}": v for k, v in sorted(sent.items()) if v})
        if single:
            mcaps = sorted(bagdir.glob("*.mcap"))
            if len(mcaps) != 1:
                raise SessionError(f"{bagdir}: expected one .mcap file, found {len(mcaps)}")
            if views is not None:
                merged = bagdir.parent / "merged.mcap"
                merge_mcap([mcaps[0], views_file], merged)
                os.replace(merged, out)
            else:
                os.replace(mcaps[0], out)
    except BaseException:
        if not single:
            shutil.rmtree(out, ignore_errors=True)  # nothing half-written
        raise
    finally:
        if single:
            shutil.rmtree(bagdir.parent, ignore_errors=True)
    return ExportSummary(out, counts)


def read_poses(path: str | Path) -> list[PoseEstimate]:
    """The poses of a ``run --jsonl`` file (:func:`youbotloc.infer.sinks.pose_record` lines),
    in time order. A torn last line is dropped; poses with a non-finite number are left out
    and counted in a warning.

    Raises:
        SessionError: missing, not the format (one line naming the file and line), or no pose.
    """
    skipped = 0

    def parse(n: int, text: str) -> PoseEstimate | None:
        nonlocal skipped
        if not text.strip():
            return None
        pose = PoseEstimate.from_dict(json.loads(text))
        if not all(math.isfinite(v) and abs(v) < 1e6 for v in (pose.x, pose.y, pose.yaw)):
            skipped += 1
            return None
        return pose
    try:
        got = read_log(path, parse, error=SessionError)
    except FileNotFoundError as err:
        raise SessionError(f"{path}: no such poses file") from err
    if got.torn:
        log.warning("%s: the last line is cut off (the run was killed?); left out", path)
    if skipped:
        log.warning("%s: %d poses with a non-finite or absurd number left out", path, skipped)
    if not got.items:
        raise SessionError(f"{path}: no poses")
    return sorted(got.items, key=lambda p: p.t_ns)


def _poses_in(sess: Session, poses: Sequence[PoseEstimate]) -> list[PoseEstimate]:
    """The poses on the session's clock and within its time (a warning counts the others);
    refused when none is."""
    if not poses:
        return []
    span = sess.span_ns()
    clock = str(sess.frames["clock"][0]) if sess.frames["clock"].size else "host_mono"
    if span is None:
        raise SessionError(f"{sess.path}: no frames to put the poses beside")
    clocks = {p.clock for p in poses}
    if clock not in clocks:
        raise SessionError(f"the poses are on the {', '.join(sorted(clocks))} clock, the "
                           f"session {sess.path} on {clock}: run over the session's replay "
                           "with timestamps: source")
    inside = [p for p in poses if p.clock == clock and span[0] <= p.t_ns <= span[1]]
    if not inside:
        raise SessionError(f"none of the {len(poses)} poses falls within the session "
                           f"{sess.path} ({span[0]} to {span[1]} ns on {clock}): poses of "
                           "another run?")
    if len(inside) < len(poses):
        log.warning("%d of %d poses are outside the session's time or clock; left out",
                    len(poses) - len(inside), len(poses))
    return inside


def _track(sess: Session, poses: Sequence[PoseEstimate]) -> SessionTrack:
    """The session's ground truth on the frames' clock (finite samples), the poses within its
    time (:func:`_poses_in`), and its start."""
    poses = _poses_in(sess, poses)
    g = sess.ground_truth
    truth: list[tuple[int, Pose2D]] = []
    if g is not None:
        tg = _local_times(sess, g["t_ns"], str(g["clock"][0]) if g["clock"].size else "", None)
        truth = [(int(t), Pose2D(float(x), float(y), float(yaw)))
                 for t, x, y, yaw in zip(tg, g["x"], g["y"], g["yaw"])
                 if math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)]
    span = sess.span_ns()
    start = min([t for t, _ in truth[:1]] + [p.t_ns for p in poses[:1]]
                + ([span[0]] if span else []))
    return SessionTrack(truth, poses, start)


def merge_mcap(inputs: Sequence[Path], out: Path) -> None:
    """One MCAP file of the messages of ``inputs`` in log-time order (their schemas, channels
    and metadata records; the first file's profile)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer as McapWriter

    files = [open(p, "rb") for p in inputs]
    try:
        readers = [make_reader(f) for f in files]
        with open(out, "wb") as fo:
            w = McapWriter(fo)
            w.start(profile=readers[0].get_header().profile, library="youbotloc")
            ids: dict[tuple[int, str, int], int] = {}

            def tagged(n: int, it: Iterator[Any]) -> Iterator[tuple[int, int, Any, Any, Any]]:
                for schema, ch, msg in it:
                    yield msg.log_time, n, schema, ch, msg
            streams = [tagged(n, r.iter_messages(log_time_order=True))
                       for n, r in enumerate(readers)]
            for _t, n, schema, ch, msg in heapq.merge(*streams, key=lambda e: (e[0], e[1])):
                sid = 0
                if schema is not None:
                    key = (n, "schema", schema.id)
                    if key not in ids:
                        ids[key] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = ids[key]
                key = (n, "channel", ch.id)
                if key not in ids:
                    ids[key] = w.register_channel(ch.topic, ch.message_encoding, sid,
                                                  dict(ch.metadata))
                w.add_message(ids[key], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            for r in readers:
                for md in r.iter_metadata():
                    w.add_metadata(md.name, dict(md.metadata))
            w.finish()
    finally:
        for f in files:
            f.close()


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
