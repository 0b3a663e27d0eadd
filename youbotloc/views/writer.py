"""The Foxglove views of a run: the topics of :mod:`~youbotloc.views.topics` on a Foxglove
context, served live (:class:`LiveViewer`), written to one MCAP file (:class:`McapViews`),
or both (:class:`Views` with both).

A :class:`Views` is a :class:`~youbotloc.infer.observer.RunObserver`: the runtime calls it from its
threads, and each call only files the work under its topic class (one slot each: the newest
wins, a replaced one is counted in :attr:`Views.dropped`). A worker thread encodes and sends
it, so neither JPEG encoding nor a slow client ever holds up the runtime. After
``open(offline=True)`` a view that records (MCAP) works on the caller's thread instead: the run
waits for nobody, and the file gets every message.

The map's scene is sent once, and again to every client that subscribes to it later. Camera
images are encoded only while something takes them (a subscribed client or the MCAP file).

Used outside the runtime (evaluation, a map build, a bag export), the same calls write the same
topics: ``with McapViews(path, ViewerConfig()) as v: v.on_map(g); v.on_pose(p); ...``.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import json
import logging
import threading
from collections import Counter, deque
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import foxglove
import numpy as np
from foxglove import messages as fg_messages
from foxglove.websocket import ChannelView, Client, ServerListener

from youbotloc.config.runtime import ViewerConfig
from youbotloc.errors import PluginError
from youbotloc.files import atomic_path
from youbotloc.localize.api import GeometricFix, MapGeometry
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.views import convert
from youbotloc.views.topics import JSON_SCHEMAS, PATHS, TOPICS, Topic

log = logging.getLogger(__name__)

#: how many true poses are kept to compare the poses with (the odometry rate x 40 s)
TRUTH_HISTORY = 2000
#: a pose farther than this from the nearest true pose in time is not compared (ns)
TRUTH_MAX_GAP_NS = 200_000_000


def _channel(topic: Topic, ctx: foxglove.Context) -> foxglove.Channel:
    if topic.encoding == "json":
        schema = foxglove.Schema(name=topic.schema, encoding="jsonschema",
                                 data=json.dumps(JSON_SCHEMAS[topic.schema]).encode())
        return foxglove.Channel(topic.name, schema=schema, message_encoding="json",
                                context=ctx)
    cls = getattr(fg_messages, topic.schema.removeprefix("foxglove."))
    return foxglove.Channel(topic.name, schema=cls.get_schema(), message_encoding="protobuf",
                            context=ctx)


def _due(last_ns: int | None, t_ns: int, period_ns: int) -> bool:
    """A rate limit's test: nothing sent yet, a period since the last one, or the time went
    back (an evaluation's next session, a replay looping): start again from ``t_ns``."""
    return last_ns is None or t_ns >= last_ns + period_ns or t_ns < last_ns


class Views:
    """The views' topics on one Foxglove context, fed through the runtime's hook.

    Args:
        config: ``runtime.viewer`` (image rate and quality, trail length, scene size).
        serve: ``(host, port)`` of a live WebSocket server (port 0: any free port).
        mcap: write the topics to this MCAP file (atomically: it appears when the views are
            finished without an error).
        name: the server's name shown in Foxglove.
    """

    def __init__(self, config: ViewerConfig, *, serve: tuple[str, int] | None = None,
                 mcap: str | Path | None = None, name: str = "youbotloc") -> None:
        self.config = config
        self.ctx = foxglove.Context()
        self._ch = {t.name: _channel(t, self.ctx) for t in TOPICS}
        self._cond = threading.Condition()
        self._pending: dict[str, Callable[[], None]] = {}
        #: work replaced by newer work before it was done, by topic class
        self.dropped: Counter[str] = Counter()
        #: messages sent, by topic
        self.sent: Counter[str] = Counter()
        self.errors = 0
        self._closed = False
        self._finished = False
        self._worker: threading.Thread | None = None
        self._synchronous = True
        self._trails: dict[str, deque[Any]] = {p: deque(maxlen=config.trail_length)
                                               for p in PATHS.values()}
        self._last_trail_ns: dict[str, int | None] = dict.fromkeys(PATHS.values())
        self._trail_period_ns = int(1e9 / config.trail_rate_hz)
        self._truth: deque[tuple[int, Pose2D]] = deque(maxlen=TRUTH_HISTORY)
        self._keyframes: np.ndarray | None = None
        self._scene: tuple[Any, Any] | None = None
        self._scene_ns = 0
        self._t_base_cam: np.ndarray | None = None
        self._map_odom: Pose2D | None = None
        self._have_odom = False
        self._fix_images = False
        self._last_image_ns: int | None = None
        self._image_period_ns = int(1e9 / config.jpeg_rate_hz)
        self._server: Any = None
        self._writer: Any = None
        self._atomic: contextlib.AbstractContextManager[Path] | None = None
        self.mcap_path = Path(mcap) if mcap is not None else None
        try:
            if self.mcap_path is not None:
                self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
                self._atomic = atomic_path(self.mcap_path)
                tmp = self._atomic.__enter__()
                self._writer = foxglove.open_mcap(tmp, context=self.ctx)
            if serve is not None:
                self._start_server(serve, name)
                self._start_worker()
        except BaseException:
            self.finish(ok=False)
            raise

    # -- set-up ---------------------------------------------------------------------------
    def _start_server(self, serve: tuple[str, int], name: str) -> None:
        host, port = serve
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self.ctx,
                                                 server_listener=_Listener(self))
        except Exception as err:  # the SDK's own error type: a port in use, a bad host
            raise PluginError(f"the live viewer cannot listen on {host}:{port}: {err}"
                              ) from err
        log.info("live viewer on ws://%s:%d (Foxglove: Open connection)", host, self.port)

    def _start_worker(self) -> None:
        if self._worker is None:
            self._synchronous = False
            self._worker = threading.Thread(target=self._work, name="views", daemon=True)
            self._worker.start()

    @property
    def port(self) -> int:
        """The live server's port (0 without one)."""
        return int(self._server.port) if self._server is not None else 0

    # -- the worker ----------------------------------------------------------------------
    def _submit(self, key: str, job: Callable[[], None], *topics: str) -> None:
        """File ``job`` under ``key`` (newest wins), or do it now when synchronous; nothing
        when none of ``topics`` (if given) has a taker."""
        if topics and not any(self.wants(t) for t in topics):
            return
        if self._synchronous:
            self._run(job)
            return
        with self._cond:
            if self._closed:
                return
            if self._pending.get(key) is not None:
                self.dropped[key.split(":")[0]] += 1
            self._pending[key] = job
            self._cond.notify()

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except Exception as err:  # one bad message must not end the views or the run
            self.errors += 1
            if self.errors in (1, 10, 100) or self.errors % 1000 == 0:
                log.warning("views: a message failed (%d so far): %s: %s", self.errors,
                            type(err).__name__, err)

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    self._cond.wait()
                jobs, self._pending = list(self._pending.values()), {}
                if not jobs and self._closed:
                    return
            for job in jobs:
                self._run(job)

    def _log(self, topic: str, msg: Any, t_ns: int) -> None:
        ch = self._ch[topic]
        if isinstance(msg, dict):
            ch.log(json.dumps(msg).encode(), log_time=max(0, int(t_ns)))
        else:
            ch.log(msg.encode(), log_time=max(0, int(t_ns)))
        self.sent[topic] += 1

    def wants(self, topic: str) -> bool:
        """Something takes ``topic`` now (a subscribed client, or the MCAP file)."""
        return bool(self._ch[topic].has_sinks())

    # -- RunObserver ---------------------------------------------------------------------
    def open(self, *, offline: bool, t_base_cam: np.ndarray | None) -> None:
        """The run starts: offline, a recording view works on the caller's thread (every
        message); otherwise on its worker."""
        self._t_base_cam = None if t_base_cam is None else np.asarray(t_base_cam, float)
        if not offline or self._server is not None:
            self._start_worker()

    def close(self) -> None:
        """Send what is filed, stop the worker (idempotent); the server and the file stay
        until :meth:`finish`."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(10.0)

    def finish(self, ok: bool = True) -> None:
        """Close, stop the server and end the MCAP file: kept when ``ok``, else removed."""
        if self._finished:
            return
        self._finished = True
        self.close()
        if self._server is not None:
            self._server.stop()
        if self._writer is not None:
            self._writer.close()
        if self._atomic is not None:
            if ok:
                self._atomic.__exit__(None, None, None)
            else:
                err = RuntimeError("views not finished")
                with contextlib.suppress(RuntimeError):
                    self._atomic.__exit__(RuntimeError, err, None)
        if self.dropped or self.errors:
            log.info("views: %d messages sent, dropped %s, %d failed", sum(self.sent.values()),
                     dict(self.dropped), self.errors)

    def __enter__(self) -> Views:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.finish(ok=exc_type is None)

    def on_map(self, geometry: MapGeometry, t_ns: int = 0) -> None:
        """The map: its scene now, and again to every later subscriber; stamped ``t_ns``
        (a recording that knows its first time puts the scene there, not at 0)."""
        self._keyframes = np.asarray(geometry.keyframes, dtype=float).reshape(-1, 4, 4)
        self._scene_ns = max(0, int(t_ns))
        self._scene = (convert.map_scene(geometry, t_ns=self._scene_ns),
                       convert.map_points(geometry, t_ns=self._scene_ns,
                                          max_points=self.config.scene_max_points))
        self.send_scene()

    def send_scene(self, topic: str | None = None) -> None:
        """(Re)send the map scene (``topic``: only that one of ``/map/scene``, ``/map/points``)."""
        scene = self._scene
        if scene is None:
            return
        for name, msg in (("/map/scene", scene[0]), ("/map/points", scene[1])):
            if topic in (None, name):
                self._submit(f"scene:{name}", functools.partial(self._log, name, msg,
                                                                 self._scene_ns))

    def on_frame(self, frame: Frame, t_ns: int) -> None:
        """A frame the run took: sent at most at the JPEG rate while something takes images
        (not when the localizer's frames are sent with their matches)."""
        if self._fix_images or not self._image_due(t_ns):
            return
        self._submit("image", lambda: self._send_image(frame, t_ns, None, ""))

    def _image_due(self, t_ns: int) -> bool:
        if not _due(self._last_image_ns, t_ns, self._image_period_ns):
            return False
        if not self.wants("/camera/image"):
            return False
        self._last_image_ns = t_ns
        return True

    def _send_image(self, frame: Frame, t_ns: int, fix: GeometricFix | None,
                    verdict: str) -> None:
        cfg = self.config
        msg, scale = convert.jpeg_image(t_ns, frame.image, quality=cfg.jpeg_quality,
                                        max_width=cfg.image_max_width)
        self._log("/camera/image", msg, t_ns)
        if fix is not None:
            self._log("/localize/matches", convert.match_annotations(
                t_ns, fix, verdict, scale=scale, max_matches=cfg.max_matches), t_ns)

    def on_fix(self, frame: Frame, t_ns: int, fix: GeometricFix, verdict: str) -> None:
        """One localization: its status and candidates; its image with the inlier matches
        at the JPEG rate."""
        self._fix_images = True
        kf = self._keyframes

        def status() -> None:
            self._log("/localize/status", convert.localize_status(frame.seq, fix, verdict), t_ns)
            self._log("/localize/candidates", convert.candidate_poses(t_ns, fix, kf), t_ns)
        self._submit("localize", status, "/localize/status", "/localize/candidates")
        if self._image_due(t_ns):
            self._submit("image", lambda: self._send_image(frame, t_ns, fix, verdict))

    def on_pose(self, pose: PoseEstimate) -> None:
        """A published pose: the newest of its path, its trail, its error against the truth,
        and ``map -> base_link`` while there is no odometry."""
        path = PATHS.get(pose.source, pose.source)
        if path not in self._trails:
            return
        p = Pose2D(pose.x, pose.y, pose.yaw)
        self._add(path, pose.t_ns, p)
        if self._truth:
            self._submit(f"error:{path}", lambda: self._send_error(path, pose.t_ns, p),
                         "/eval/error")
        if not self._have_odom and pose.source in ("cnn", "geometric"):
            self._submit("tf", lambda: self._send_tf(pose.t_ns, None, p), "/tf")

    def _add(self, path: str, t_ns: int, p: Pose2D) -> None:
        """A pose of ``path``: the newest now, its trail at most at ``trail_rate_hz`` (the
        trail keeps Foxglove poses, each made once)."""
        trail = self._trails[path]
        frame = "odom" if path == "odom" else "map"
        msg = convert.planar_pose(p)
        with self._cond:
            trail.append(msg)
            due = _due(self._last_trail_ns[path], t_ns, self._trail_period_ns)
            if due:
                self._last_trail_ns[path] = t_ns
        self._submit(f"pose:{path}", lambda: self._log(
            f"/pose/{path}", convert.pose_in_frame(t_ns, p, frame), t_ns), f"/pose/{path}")
        if not due:
            return

        def send_trail() -> None:
            with self._cond:
                poses = list(trail)
            self._log(f"/trail/{path}", fg_messages.PosesInFrame(
                timestamp=convert.timestamp(t_ns), frame_id=frame, poses=poses), t_ns)
        self._submit(f"trail:{path}", send_trail, f"/trail/{path}")

    def _send_error(self, path: str, t_ns: int, p: Pose2D) -> None:
        truth = self.truth_at(t_ns)
        if truth is not None:
            self._log("/eval/error", convert.pose_error(path, p, truth), t_ns)

    def truth_at(self, t_ns: int) -> Pose2D | None:
        """The true pose at ``t_ns``, interpolated between the two nearest known ones (None
        when none is within :data:`TRUTH_MAX_GAP_NS`)."""
        with self._cond:
            hist = list(self._truth)
        if not hist:
            return None
        after = next((i for i in range(len(hist) - 1, -1, -1) if hist[i][0] <= t_ns), None)
        if after is None:
            t1, p1 = hist[0]
            return p1 if t1 - t_ns <= TRUTH_MAX_GAP_NS else None
        t0, p0 = hist[after]
        if after + 1 >= len(hist):
            return p0 if t_ns - t0 <= TRUTH_MAX_GAP_NS else None
        t1, p1 = hist[after + 1]
        if t1 - t0 > 2 * TRUTH_MAX_GAP_NS:
            return p0 if t_ns - t0 <= TRUTH_MAX_GAP_NS else None
        a = (t_ns - t0) / (t1 - t0) if t1 > t0 else 0.0
        dyaw = float(np.angle(np.exp(1j * (p1.yaw - p0.yaw))))
        return Pose2D(p0.x + a * (p1.x - p0.x), p0.y + a * (p1.y - p0.y), p0.yaw + a * dyaw)

    def on_odometry(self, t_ns: int, odom: Pose2D, map_odom: Pose2D | None) -> None:
        """Odometry: its pose and trail in ``odom``, and the transforms."""
        self._have_odom = True
        if map_odom is not None:
            self._map_odom = map_odom
        self._add("odom", t_ns, odom)
        mo = self._map_odom
        self._submit("tf", lambda: self._send_tf(t_ns, mo, odom), "/tf")

    def _send_tf(self, t_ns: int, map_odom: Pose2D | None, base: Pose2D) -> None:
        items = []
        if self._have_odom:
            items.append(convert.transform(t_ns, "map", "odom", map_odom or Pose2D(0, 0, 0)))
            items.append(convert.transform(t_ns, "odom", "base_link", base))
        else:
            items.append(convert.transform(t_ns, "map", "base_link", base))
        if self._t_base_cam is not None:
            items.append(convert.transform(t_ns, "base_link", "camera", self._t_base_cam))
        self._log("/tf", convert.transforms(items), t_ns)

    def on_truth(self, t_ns: int, pose: Pose2D) -> None:
        """The true pose (where it is known): kept to measure the others, and shown."""
        with self._cond:
            self._truth.append((t_ns, pose))
        self._add("truth", t_ns, pose)

    def on_status(self, t_ns: int, text: str) -> None:
        self._submit("status", lambda: self._log("/status", convert.log_message(t_ns, text),
                                                 t_ns), "/status")


class _Listener(ServerListener):
    """Sends the map scene again to a client that subscribes to it."""

    def __init__(self, views: Views) -> None:
        self.views = views

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic in ("/map/scene", "/map/points"):
            self.views.send_scene(channel.topic)


class LiveViewer(Views):
    """A live Foxglove WebSocket server of the views' topics at ``host:port``
    (``runtime.viewer.address``; open it in Foxglove with "Open connection",
    ``ws://HOST:PORT``)."""

    def __init__(self, config: ViewerConfig, host: str = "127.0.0.1", port: int = 8765, *,
                 name: str = "youbotloc") -> None:
        super().__init__(config, serve=(host, port), name=name)


class McapViews(Views):
    """The views' topics written to one MCAP file, atomically: it appears when the views
    finish without an error (a ``with`` block, or :meth:`finish`), and nothing is left
    otherwise. Offline (``open(offline=True)``, or never opened) every message is written."""

    def __init__(self, path: str | Path, config: ViewerConfig | None = None) -> None:
        super().__init__(config or ViewerConfig(), mcap=path)


def write_track(path: Path, truth: Sequence[tuple[int, Pose2D]], poses: Sequence[PoseEstimate],
                geometry: MapGeometry | None, start_ns: int,
                config: ViewerConfig | None = None) -> dict[str, int]:
    """A recorded track's views to one MCAP file (``bag export --map/--poses``): the map's
    scene at ``start_ns``, the ground truth and the poses of the view's paths, in time order
    (the truth before a pose of the same time: it measures it). Returns the messages sent per
    topic."""
    with McapViews(path, config or ViewerConfig()) as v:
        v.open(offline=True, t_base_cam=None)
        if geometry is not None:
            v.on_map(geometry, t_ns=start_ns)
        shown: list[tuple[int, int, Pose2D | PoseEstimate]] = [
            (p.t_ns, 1, p) for p in poses if p.source in PATHS]
        items = heapq.merge([(t, 0, p) for t, p in truth], shown, key=lambda e: (e[0], e[1]))
        for t_ns, _kind, item in items:
            if isinstance(item, PoseEstimate):
                v.on_pose(item)
            else:
                v.on_truth(t_ns, item)
        v.close()
        return dict(v.sent)
