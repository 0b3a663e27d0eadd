"""Cameras: a ZED-style stereo camera over V4L2 (``v4l2``) and file replay (``replay``).

Both run their capture on a thread and hold only the newest frame, so a slow consumer never
builds a backlog and never blocks the capture; :meth:`~youbotloc.drivers.api.Camera.latest`
returns at once when a new frame is there. The shared work (thread, newest-frame slot,
statistics, reconnect with backoff, gap bookkeeping, events) lives in :class:`ThreadedCamera`;
a backend implements three hooks: ``_connect()``, ``_capture()`` (one frame) and
``_disconnect()``.

Capture times (``Frame.t_ns``, on ``ctx.clock``) come from the V4L2 buffer timestamp
(``CAP_PROP_POS_MSEC``: ``CLOCK_MONOTONIC`` at start of exposure) when the backend gives a
plausible one (``stamp_source="v4l2_buffer"``), else from the host clock right after the
dequeue (``"dequeue"``); replay stamps ``"file"``.

Frame ``meta`` keys: ``age_ns`` (capture to hand-out), ``t_dequeue_ns``, ``gap_before_ns``
(first frame after a reconnect: time since the last frame before the loss), and for replay
``source_t_ns``, ``source_clock``, ``file``, ``index``, ``loop`` and, when the frame is a JPEG
or 8-bit PNG file shown as it is, ``source_bytes`` and ``source_format`` (``"jpeg"``/``"png"``:
the recorder stores those bytes instead of encoding the image again).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import logging
import os
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from youbotloc.clock import HOST_MONO, Clock, MonotonicClock, s_to_ns
from youbotloc.drivers import v4l2_discovery as discovery
from youbotloc.drivers import zed
from youbotloc.drivers.api import Camera, CameraStats
from youbotloc.errors import (
    ConfigError,
    DeviceIOError,
    DeviceStatusError,
    PermissionDeniedError,
    ProtocolError,
    SessionError,
    YoubotlocError,
)
from youbotloc.types import Frame

log = logging.getLogger(__name__)

Eye = Literal["left", "right"]


@dataclass
class CaptureStats(CameraStats):
    """:class:`CameraStats` plus what a capture thread can tell.

    Attributes:
        skipped: frames captured but replaced by a newer one before any consumer took them.
        read_errors: failed reads (each one; a run of them means unplugged).
        decode_errors: buffers that were not a whole frame (counted in ``dropped`` too).
        gaps: reconnects after which frames flowed again; ``gap_ns_total`` their summed length.
        connected: the device is open now.
        stamps_v4l2 / stamps_dequeue: frames stamped from each source.
        stamp_fallbacks: buffer timestamps refused as implausible (then the dequeue time).
        last_error: the latest problem, for status lines.
    """

    skipped: int = 0
    read_errors: int = 0
    decode_errors: int = 0
    gaps: int = 0
    gap_ns_total: int = 0
    connected: bool = False
    stamps_v4l2: int = 0
    stamps_dequeue: int = 0
    stamp_fallbacks: int = 0
    last_error: str = ""


@dataclass(frozen=True)
class CameraEvent:
    """Something the recorder should log (``events.jsonl``): a loss, a reconnect, the end.

    ``kind`` is ``"disconnected"``, ``"reconnect_failed"``, ``"reconnected"``,
    ``"stamp_fallback"`` or ``"end"``. ``gap_ns`` (on ``reconnect_failed`` and ``reconnected``)
    is the outage so far, from the last frame before the loss; the exact gap between frames is
    on the next frame's ``meta["gap_before_ns"]``.
    """

    t_ns: int
    clock: str
    kind: str
    detail: str = ""
    gap_ns: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Captured:
    """What a backend's ``_capture()`` hands the base class for one frame."""

    image: np.ndarray
    t_ns: int
    stamp_source: str
    right: np.ndarray | None = None
    dropped_before: int = 0
    duplicate: bool = False
    meta: dict[str, Any] = field(default_factory=dict)


class ThreadedCamera(Camera):
    """Base of the cameras here: a capture thread feeding a newest-frame slot.

    Subclasses implement ``_connect()`` (open and configure; raise a
    :class:`~youbotloc.errors.YoubotlocError` with a clear message), ``_capture()`` (block for
    one frame; return ``None`` at the end of a finite source; raise
    :class:`~youbotloc.errors.DeviceIOError` when the device is lost) and ``_disconnect()``.
    They set ``_reconnect`` / backoff attributes to get reconnects, and ``_lockstep`` to make the
    producer wait until each frame was taken (replay as fast as possible).

    In virtual time (``ctx.clock.is_virtual``) the capture thread takes part in the clock
    (:meth:`~youbotloc.clock.VirtualClock.participant`) and waits by sleeping on it; so does
    :meth:`latest`, so a consumer that is a participant lets time move while it waits.
    """

    #: how long a virtual-time waiter sleeps between looks at the slot (ns, on the clock).
    VIRTUAL_POLL_NS = 2_000_000
    #: wall seconds :meth:`close` waits for the capture thread.
    JOIN_TIMEOUT_S = 5.0

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.clock: Clock = ctx.clock
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._seq = -1
        self._taken = -1
        self._stats = CaptureStats()
        self._events: deque[CameraEvent] = deque(maxlen=1000)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._fatal: BaseException | None = None
        self._finished = False
        self._gap_from_ns: int | None = None
        self._last_t_ns: int | None = None
        self._reconnect = False
        self._backoff = (0.5, 5.0, 2.0)  # initial s, max s, factor
        self._lockstep = False

    # --- hooks -------------------------------------------------------------------------------
    def _connect(self) -> None:
        raise NotImplementedError

    def _capture(self) -> Captured | None:
        raise NotImplementedError

    def _disconnect(self) -> None:
        raise NotImplementedError

    # --- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Connect (errors raise here, with the reason) and start the capture thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._fatal = None
        self._finished = False
        self._connect()
        self._stats.connected = True
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__}-capture",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the capture thread and release the device; safe to call twice."""
        thread, self._thread = self._thread, None
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if thread is not None:
            self._join(thread)
            if thread.is_alive():
                log.warning("%s: capture thread did not stop within %.0f s; leaving the device "
                            "open", type(self).__name__, self.JOIN_TIMEOUT_S)
                return
        self._disconnect_quietly()
        self._stats.connected = False

    def _join(self, thread: threading.Thread) -> None:
        if not self.clock.is_virtual:
            thread.join(self.JOIN_TIMEOUT_S)
            return
        # The thread may be asleep on the virtual clock: sleeping here lets time move on.
        deadline = time.monotonic() + self.JOIN_TIMEOUT_S  # wall time, a bound only
        while thread.is_alive() and time.monotonic() < deadline:
            thread.join(0.005)
            if thread.is_alive():
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS)

    def _disconnect_quietly(self) -> None:
        try:
            self._disconnect()
        except Exception as err:  # releasing a lost device may fail; say so only
            log.debug("%s: release failed: %s", type(self).__name__, err)

    # --- consumer side -----------------------------------------------------------------------
    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """The newest frame with ``seq > newer_than``, waiting up to ``timeout_s`` on the
        driver's clock; ``None`` on timeout or at the end of a finite source.

        Raises:
            YoubotlocError: the capture thread stopped on an error it cannot recover from.
        """
        deadline = self.clock.now_ns() + s_to_ns(max(0.0, timeout_s))

        def ready() -> bool:
            f = self._frame
            return ((f is not None and f.seq > newer_than) or self._fatal is not None
                    or self._finished or self._stop.is_set())

        if self.clock.is_virtual:
            while True:
                with self._cond:
                    if ready():
                        break
                now = self.clock.now_ns()
                if now >= deadline:
                    break
                self.clock.sleep_until_ns(min(deadline, now + self.VIRTUAL_POLL_NS))
        else:
            with self._cond:
                while not ready():
                    remaining = deadline - self.clock.now_ns()
                    if remaining <= 0:
                        break
                    self._cond.wait(remaining / 1e9)
        with self._cond:
            f = self._frame
            if f is None or f.seq <= newer_than:
                if self._fatal is not None:
                    err = self._fatal
                    if isinstance(err, YoubotlocError):
                        raise type(err)(str(err)) from err
                    raise DeviceIOError(f"camera capture stopped: {err}") from err
                return None
            self._taken = max(self._taken, f.seq)
            age = self.clock.now_ns() - f.t_ns if f.clock == self.clock.name else 0
            self._stats.last_age_ns = age
            self._cond.notify_all()
        return dataclasses.replace(f, meta={**f.meta, "age_ns": age})

    @property
    def stats(self) -> CaptureStats:
        """A snapshot of the counters."""
        with self._cond:
            return dataclasses.replace(self._stats)

    @property
    def finished(self) -> bool:
        """True once a finite source delivered its last frame and that frame was taken."""
        with self._cond:
            return self._finished and (self._frame is None or self._taken >= self._frame.seq)

    def pop_events(self) -> list[CameraEvent]:
        """Events since the last call (disconnects, reconnects, stamp fallbacks, end)."""
        with self._cond:
            out = list(self._events)
            self._events.clear()
            return out

    # --- capture thread ----------------------------------------------------------------------
    def _event(self, kind: str, detail: str = "", gap_ns: int | None = None) -> None:
        ev = CameraEvent(self.clock.now_ns(), self.clock.name, kind, detail, gap_ns)
        with self._cond:
            self._events.append(ev)

    def _run(self) -> None:
        with _participation(self.clock):
            try:
                self._loop()
            except BaseException as err:  # handed to the consumer by latest()
                if not isinstance(err, YoubotlocError):
                    log.exception("%s: capture thread failed", type(self).__name__)
                else:
                    log.error("%s: %s", type(self).__name__, err)
                with self._cond:
                    self._fatal = err
                    self._stats.last_error = str(err)
                    self._stats.connected = False
            finally:
                with self._cond:
                    self._finished = True
                    self._cond.notify_all()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                cap = self._capture()
            except DeviceIOError as err:
                if not self._reconnect or self._stop.is_set():
                    raise
                self._recover(err)
                continue
            if cap is None:
                if not self._stop.is_set():
                    self._event("end")
                return
            self._publish(cap)

    def _sleep_until(self, t_ns: int) -> bool:
        """Sleep on the clock until ``t_ns`` unless stopped; True when stopped."""
        if self.clock.is_virtual:
            self.clock.sleep_until_ns(t_ns)
            return self._stop.is_set()
        while True:
            remaining = t_ns - self.clock.now_ns()
            if remaining <= 0:
                return self._stop.is_set()
            if self._stop.wait(remaining / 1e9):
                return True

    def _sleep_s(self, seconds: float) -> bool:
        """Sleep on the clock unless stopped; True when stopped."""
        return self._sleep_until(self.clock.now_ns() + s_to_ns(seconds))

    def _recover(self, err: BaseException) -> None:
        lost_at = self._last_t_ns if self._last_t_ns is not None else self.clock.now_ns()
        with self._cond:
            self._stats.connected = False
            self._stats.last_error = str(err)
        log.warning("%s: lost the camera (%s); reconnecting", type(self).__name__, err)
        self._event("disconnected", str(err))
        self._disconnect_quietly()
        delay, max_delay, factor = self._backoff
        attempts = 0
        last_msg = ""
        while not self._stop.is_set():
            if self._sleep_s(delay):
                return
            attempts += 1
            try:
                self._connect()
            except YoubotlocError as e:
                msg = str(e)
                with self._cond:
                    self._stats.last_error = msg
                if msg != last_msg:
                    log.info("%s: reconnect attempt %d failed: %s", type(self).__name__,
                             attempts, msg)
                    self._event("reconnect_failed", msg, self.clock.now_ns() - lost_at)
                    last_msg = msg
                delay = min(max_delay, delay * factor)
                continue
            with self._cond:
                self._stats.reconnects += 1
                self._stats.connected = True
                self._stats.last_error = ""
            self._gap_from_ns = lost_at
            self._last_t_ns = None
            log.warning("%s: camera back after %d attempt(s)", type(self).__name__, attempts)
            self._event("reconnected", f"after {attempts} attempt(s)",
                        self.clock.now_ns() - lost_at)
            return

    def _publish(self, cap: Captured) -> None:
        if cap.duplicate:
            with self._cond:
                self._stats.duplicate += 1
            return
        meta = dict(cap.meta)
        gap = None
        if self._gap_from_ns is not None:
            gap = max(0, cap.t_ns - self._gap_from_ns)
            meta["gap_before_ns"] = gap
            self._gap_from_ns = None
        self._last_t_ns = cap.t_ns
        if self._lockstep:
            self._wait_taken()
        with self._cond:
            if self._stop.is_set() and self._lockstep:
                return
            self._seq += 1
            if self._frame is not None and self._taken < self._frame.seq:
                self._stats.skipped += 1
            self._frame = Frame(t_ns=cap.t_ns, clock=self._frame_clock(), seq=self._seq,
                                image=cap.image, stamp_source=cap.stamp_source, right=cap.right,
                                dropped_before=cap.dropped_before, meta=meta)
            self._stats.new += 1
            self._stats.dropped += cap.dropped_before
            if cap.stamp_source == "v4l2_buffer":
                self._stats.stamps_v4l2 += 1
            elif cap.stamp_source == "dequeue":
                self._stats.stamps_dequeue += 1
            if gap is not None:
                self._stats.gaps += 1
                self._stats.gap_ns_total += gap
            self._cond.notify_all()

    def _frame_clock(self) -> str:
        return self.clock.name

    def _wait_taken(self) -> None:
        """Block the producer until the current frame was handed out (lockstep)."""
        def taken() -> bool:
            return (self._frame is None or self._taken >= self._frame.seq
                    or self._stop.is_set())
        if self.clock.is_virtual:
            while True:
                with self._cond:
                    if taken():
                        return
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS // 2)
        with self._cond:
            while not taken():
                self._cond.wait(0.1)


def _participation(clock: Clock) -> contextlib.AbstractContextManager[Any]:
    """``participant()`` of the virtual clock under ``clock`` (through ``DriftingClock.base``)."""
    c: Any = clock
    while c is not None and clock.is_virtual:
        part = getattr(c, "participant", None)
        if callable(part):
            return part()  # type: ignore[no-any-return]
        c = getattr(c, "base", None)
    return contextlib.nullcontext()


# ==================================================================================================
# V4L2
# ==================================================================================================

@dataclass(frozen=True)
class V4l2CameraConfig:
    """``camera: {plugin: v4l2, params: {...}}``.

    Attributes:
        device: ``/dev/video0``, a ``/dev/v4l/by-id/...`` link, or an index (``0``); empty:
            the first ZED found by its USB ids (with ``serial`` if given).
        serial: with no ``device``, take the ZED with this USB serial.
        mode: ``VGA`` (1344x376 side by side), ``HD720``, ``HD1080``, ``HD2K``, or ``WxH`` of the
            whole frame for another camera.
        fps: frames per second (a ZED mode offers only some: VGA 15/30/60/100, HD720 15/30/60,
            HD1080 15/30, HD2K 15).
        pixel_format: ``YUYV`` (raw, what the ZED sends) or ``MJPG``.
        layout: ``sbs`` splits the side-by-side frame; ``mono`` keeps the whole frame.
        eye: which eye becomes ``Frame.image`` (the thesis used the left).
        both_eyes: also convert the right eye into ``Frame.right``.
        calibration: a ``SN<serial>.conf`` file, or a folder holding one per camera.
        rectify: undistort and rectify with the calibration.
        buffer_count: V4L2 buffers (1..10); 2 keeps latency low.
        timestamps: ``auto`` (buffer time when plausible, else dequeue time), ``v4l2_buffer``
            (refuse a backend without buffer times) or ``dequeue``.
        max_stamp_age_s: a buffer time older than this at dequeue is refused as implausible.
        fps_tolerance: relative difference allowed between the fps asked for and read back.
        max_read_failures: failed reads in a row that count as a lost camera.
        reconnect: reconnect after a loss (else the error reaches the consumer).
        reconnect_initial_s / reconnect_max_s / reconnect_factor: the backoff.
    """

    device: int | str | None = None
    serial: int | str | None = None
    mode: str = "VGA"
    fps: float = field(default=30.0, metadata={"gt": 0.0, "max": 1000.0})
    pixel_format: Literal["YUYV", "MJPG"] = "YUYV"
    layout: Literal["sbs", "mono"] = "sbs"
    eye: Eye = "left"
    both_eyes: bool = False
    calibration: Path | None = None
    rectify: bool = False
    buffer_count: int = field(default=2, metadata={"min": 1, "max": 10})
    timestamps: Literal["auto", "v4l2_buffer", "dequeue"] = "auto"
    max_stamp_age_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    fps_tolerance: float = field(default=0.05, metadata={"min": 0.0, "max": 1.0})
    max_read_failures: int = field(default=3, metadata={"min": 1, "max": 1000})
    reconnect: bool = True
    reconnect_initial_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})
    reconnect_max_s: float = field(default=5.0, metadata={"gt": 0.0, "max": 3600.0})
    reconnect_factor: float = field(default=2.0, metadata={"min": 1.0, "max": 10.0})

    def zed_mode(self) -> zed.ZedMode | None:
        """The ZED mode ``mode`` names, ``None`` for a ``WxH`` size."""
        if zed.parse_size(self.mode):
            return None
        return zed.mode_by_name(self.mode)

    def frame_size(self) -> tuple[int, int]:
        """``(width, height)`` of the whole frame the camera sends."""
        size = zed.parse_size(self.mode)
        if size:
            return size
        return zed.mode_by_name(self.mode).sbs_size

    def validate(self) -> None:
        size = zed.parse_size(self.mode)
        if size is None:
            m = zed.mode_by_name(self.mode)  # ValueError lists the modes
            if int(self.fps) != self.fps or int(self.fps) not in m.fps:
                raise ValueError(f"mode {m.name} runs at {', '.join(map(str, m.fps))} fps, "
                                 f"not {self.fps:g}")
        else:
            w, h = size
            if w <= 0 or h <= 0:
                raise ValueError(f"mode {self.mode!r}: size must be positive")
            step = 4 if (self.layout == "sbs" and self.pixel_format == "YUYV") else 2
            if self.layout == "sbs" and w % step:
                raise ValueError(f"mode {self.mode!r}: a side-by-side width must be a multiple "
                                 f"of {step}")
        if self.rectify and self.calibration is None:
            raise ValueError("rectify needs a calibration file (calibration: .../SN<serial>.conf)")
        if self.rectify and (size is not None or self.layout != "sbs"):
            raise ValueError("rectify works with a ZED mode and layout: sbs")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be >= reconnect_initial_s")


CaptureFactory = Callable[..., Any]


class V4l2Camera(ThreadedCamera):
    """A ZED (or any UVC camera) through OpenCV's V4L2 backend.

    Args:
        config: the params.
        ctx: the device context (its clock stamps every frame).
        capture_factory: ``cv2.VideoCapture`` (the default) or a stand-in with its interface.
        sysfs_root / dev_root: where discovery looks (tests pass a fake tree).
        buffer_clock: the clock of V4L2 buffer timestamps (``CLOCK_MONOTONIC``). When ``None``
            and ``ctx.clock`` is the host monotonic clock (or a virtual one standing in for it),
            buffer times are taken as they are; otherwise the offset between the two clocks is
            measured at each connect.
    """

    Config = V4l2CameraConfig

    def __init__(self, config: V4l2CameraConfig, ctx: Any, *,
                 capture_factory: CaptureFactory | None = None,
                 sysfs_root: str | Path = discovery.SYSFS_ROOT,
                 dev_root: str | Path = discovery.DEV_ROOT,
                 buffer_clock: Clock | None = None) -> None:
        super().__init__(ctx)
        self.config = config
        self._factory = capture_factory or cv2.VideoCapture
        self._sysfs_root = Path(sysfs_root)
        self._dev_root = Path(dev_root)
        self._buffer_clock = buffer_clock
        self._reconnect = config.reconnect
        self._backoff = (config.reconnect_initial_s, config.reconnect_max_s,
                         config.reconnect_factor)
        self._mode = config.zed_mode()
        self._size = config.frame_size()
        self._cap: Any = None
        self._node: str = ""
        self._info: discovery.VideoDevice | None = None
        self._serial: str | None = None if config.serial is None else str(config.serial)
        self._negotiated: dict[str, Any] = {}
        self._calib: zed.ZedCalibration | None = None
        self._maps: zed.RectifyMaps | None = None
        self._offset_ns = 0
        self._last_buffer_ns: int | None = None
        self._warned_stamp = False
        self._last_stamp_source = ""

    @classmethod
    def check_available(cls) -> str | None:
        if not sys.platform.startswith("linux"):
            return "V4L2 cameras need Linux"
        try:
            if not cv2.videoio_registry.hasBackend(cv2.CAP_V4L2):
                return "this OpenCV build has no V4L2 backend"
        except AttributeError:  # very old OpenCV: assume it is there
            return None
        return None

    # --- device resolution -------------------------------------------------------------------
    def _resolve(self) -> tuple[Any, str]:
        """(what to hand ``VideoCapture``, the node name for messages)."""
        dev = "" if self.config.device is None else str(self.config.device).strip()
        if not dev:
            found = discovery.find_zed(self._sysfs_root, self._dev_root, self._serial)
            if found is None:
                want = f" with serial {self._serial}" if self._serial else ""
                raise DeviceIOError(
                    f"no ZED camera{want} found (USB vendor 2b03 under "
                    f"{self._sysfs_root / 'class/video4linux'}): plug it in, or set "
                    f"camera.params.device to /dev/videoN")
            self._info = found
            return found.node, found.node
        if dev.isdigit():
            node = str(self._dev_root / f"video{int(dev)}")
            self._info = discovery.info_for_node(node, self._sysfs_root, self._dev_root)
            return int(dev), node
        if re.fullmatch(r"video\d+", dev):
            dev = str(self._dev_root / dev)
        real = os.path.realpath(dev) if os.path.islink(dev) else dev
        self._info = discovery.info_for_node(real, self._sysfs_root, self._dev_root)
        return real, dev if real == dev else f"{dev} ({real})"

    # --- hooks -------------------------------------------------------------------------------
    def _connect(self) -> None:
        target, node = self._resolve()
        self._node = node
        if self._info is not None and self._info.serial and not self._serial:
            self._serial = self._info.serial
        if self.config.calibration is not None and self._calib is None:
            self._load_calibration()  # before opening: a bad file leaves nothing open
        try:
            cap = self._factory(target, cv2.CAP_V4L2)
        except Exception as err:  # cv2 raises cv2.error or SystemError
            raise DeviceIOError(f"camera {node}: cannot open: {err}") from err
        if not cap.isOpened():
            with contextlib.suppress(Exception):
                cap.release()
            path = node.split(" ")[0]
            if isinstance(target, str) and os.path.exists(target) and not os.access(
                    target, os.R_OK | os.W_OK):
                raise PermissionDeniedError(
                    f"camera {node}: permission denied (add the user to the 'video' group: "
                    f"sudo usermod -aG video $USER, then log in again)")
            raise DeviceIOError(f"camera {path}: cannot open with the V4L2 backend (unplugged, "
                                f"busy in another program, or not a capture node)")
        try:
            self._configure(cap)
        except BaseException:
            with contextlib.suppress(Exception):
                cap.release()
            raise
        self._cap = cap
        self._last_buffer_ns = None
        self._offset_ns = self._measure_offset()
        log.info("camera %s: %s", node, self._negotiated)

    def _configure(self, cap: Any) -> None:
        cfg = self.config
        w, h = self._size
        cap.set(cv2.CAP_PROP_FOURCC, zed.fourcc_code(cfg.pixel_format))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        cap.set(cv2.CAP_PROP_FPS, float(cfg.fps))
        cap.set(cv2.CAP_PROP_BUFFERSIZE, cfg.buffer_count)
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0 if cfg.pixel_format == "YUYV" else 1)
        got_w = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
        got_h = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        got_fps = float(cap.get(cv2.CAP_PROP_FPS))
        got_fourcc = zed.fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        got_buffers = int(cap.get(cv2.CAP_PROP_BUFFERSIZE))
        problems = []
        if (got_w, got_h) != (w, h):
            problems.append(f"size {got_w}x{got_h} instead of {w}x{h}")
        if got_fourcc and got_fourcc != cfg.pixel_format:
            problems.append(f"pixel format {got_fourcc} instead of {cfg.pixel_format}")
        if got_fps > 0 and abs(got_fps - cfg.fps) > cfg.fps_tolerance * cfg.fps:
            problems.append(f"{got_fps:g} fps instead of {cfg.fps:g}")
        if problems:
            hint = self._mismatch_hint(got_w, got_h)
            raise DeviceStatusError(f"camera {self._node} did not take {self._mode_text()}: it "
                                    f"runs {'; '.join(problems)}{hint}")
        if not got_fourcc:
            log.warning("camera %s: cannot read back the pixel format", self._node)
        if got_fps <= 0:
            log.warning("camera %s: cannot read back the frame rate; the fps is not checked",
                        self._node)
        self._negotiated = {"width": got_w, "height": got_h, "fps": got_fps if got_fps > 0 else
                            float(cfg.fps), "fourcc": got_fourcc or cfg.pixel_format,
                            "buffer_count": got_buffers if got_buffers > 0 else None,
                            "backend": _backend_name(cap)}

    def _mode_text(self) -> str:
        w, h = self._size
        name = f"{self._mode.name} " if self._mode else ""
        return f"{name}{w}x{h} at {self.config.fps:g} fps {self.config.pixel_format}"

    def _mismatch_hint(self, got_w: int, got_h: int) -> str:
        if self._mode is None:
            return ""
        vga = zed.MODES["VGA"]
        usb2 = self._info is not None and self._info.usb3 is False
        if (got_w, got_h) == vga.sbs_size and self._mode.name != "VGA":
            return (" (a ZED on USB 2 runs only VGA" + (", and this one is on USB 2" if usb2
                    else "") + ": plug it into a USB 3 port or set mode: VGA)")
        if usb2:
            return " (the camera is on a USB 2 port: only VGA works there)"
        got = zed.mode_for_sbs_size(got_w, got_h)
        if got is None:
            return (" (not a ZED side-by-side size: is this the right /dev/video node? "
                    "`youbotloc doctor` lists the cameras)")
        return f" (it offers {got.name}: check the mode and fps, {self._mode.name} runs at " \
               f"{'/'.join(map(str, self._mode.fps))} fps)"

    def _measure_offset(self) -> int:
        """``ctx.clock - buffer clock`` in ns (0 when they are the same clock)."""
        if self._buffer_clock is None and (self.clock.is_virtual or isinstance(
                self.clock, MonotonicClock) or self.clock.name == HOST_MONO):
            return 0
        bc = self._buffer_clock or MonotonicClock()
        best: tuple[int, int] | None = None
        for _ in range(5):
            a = self.clock.now_ns()
            b = bc.now_ns()
            c = self.clock.now_ns()
            if best is None or c - a < best[0]:
                best = (c - a, (a + c) // 2 - b)
        assert best is not None
        return best[1]

    def _load_calibration(self) -> None:
        assert self.config.calibration is not None
        self._calib = zed.load_calibration(self.config.calibration, self._serial)
        if self._mode is not None:
            stereo = self._calib.for_mode(self._mode)
            if self.config.rectify:
                self._maps = zed.rectify_maps(stereo, self._mode.eye_size)

    def _disconnect(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()

    def _stamp(self, pos_msec: float, t_deq: int) -> tuple[int, str, int | None]:
        """(t_ns on ctx.clock, stamp source, raw buffer time ns or None)."""
        mode = self.config.timestamps
        buffer_ns = int(round(pos_msec * 1e6)) if pos_msec and pos_msec > 0 else None
        if mode == "dequeue":
            return t_deq, "dequeue", buffer_ns
        if buffer_ns is None:
            if mode == "v4l2_buffer":
                raise DeviceStatusError(f"camera {self._node}: the backend gives no V4L2 buffer "
                                        f"timestamps (set timestamps: auto or dequeue)")
            return t_deq, "dequeue", None
        t = buffer_ns + self._offset_ns
        age = t_deq - t
        plausible = -1_000_000 <= age <= s_to_ns(self.config.max_stamp_age_s) and (
            self._last_buffer_ns is None or buffer_ns >= self._last_buffer_ns)
        if plausible:
            return t, "v4l2_buffer", buffer_ns
        if mode == "v4l2_buffer":
            raise DeviceStatusError(f"camera {self._node}: buffer timestamp {age / 1e6:.1f} ms "
                                    f"from the dequeue time: not CLOCK_MONOTONIC?")
        with self._cond:
            self._stats.stamp_fallbacks += 1
        if not self._warned_stamp:
            self._warned_stamp = True
            log.warning("camera %s: buffer timestamp %.1f ms away from the dequeue time; "
                        "stamping frames at dequeue instead", self._node, age / 1e6)
            self._event("stamp_fallback", f"buffer timestamp {age / 1e6:.1f} ms from dequeue")
        return t_deq, "dequeue", buffer_ns

    def _capture(self) -> Captured | None:
        cfg = self.config
        w, h = self._size
        failures = 0
        lost = 0
        while True:
            if self._stop.is_set():
                return None
            cap = self._cap
            if cap is None:
                raise DeviceIOError(f"camera {self._node}: not open")
            try:
                ok, buf = cap.read()
            except Exception as err:  # cv2.error on a vanished device
                ok, buf = False, None
                log.debug("camera %s: read raised %s", self._node, err)
            t_deq = self.clock.now_ns()
            if not ok or buf is None:
                failures += 1
                with self._cond:
                    self._stats.read_errors += 1
                if failures >= cfg.max_read_failures:
                    raise DeviceIOError(f"camera {self._node}: {failures} reads failed in a row "
                                        f"(unplugged?)")
                continue
            failures = 0
            t_ns, source, buffer_ns = self._stamp(float(cap.get(cv2.CAP_PROP_POS_MSEC)), t_deq)
            if (buffer_ns is not None and self._last_buffer_ns is not None
                    and buffer_ns == self._last_buffer_ns):
                return Captured(np.empty((0, 0, 3), np.uint8), t_ns, source, duplicate=True)
            try:
                image, right = zed.decode_eyes(
                    np.asarray(buf), width=w, height=h, pixel_format=cfg.pixel_format,
                    sbs=cfg.layout == "sbs", eye=cfg.eye, both=cfg.both_eyes)
            except ProtocolError as err:
                lost += 1
                with self._cond:
                    self._stats.decode_errors += 1
                log.warning("camera %s: dropped a frame: %s", self._node, err)
                continue
            if buffer_ns is not None:
                self._last_buffer_ns = buffer_ns
            if self._maps is not None:
                image = self._maps.apply(image, cfg.eye)
                if right is not None:
                    right = image if cfg.eye == "right" else self._maps.apply(right, "right")
            # the spacing already covers frames lost to decode errors; never count them twice
            dropped = max(lost, self._estimate_dropped(t_ns, source))
            self._last_stamp_source = source
            return Captured(image=image, t_ns=t_ns, stamp_source=source, right=right,
                            dropped_before=dropped,
                            meta={"t_dequeue_ns": t_deq, "buffer_t_ns": buffer_ns})

    def _estimate_dropped(self, t_ns: int, source: str) -> int:
        """Frames missing between the previous frame and this one, from their spacing."""
        prev = self._last_t_ns
        if prev is None:
            return 0
        period = 1e9 / float(self._negotiated.get("fps") or self.config.fps)
        dt = t_ns - prev
        threshold = 1.5 if source == "v4l2_buffer" else 2.5  # dequeue times jitter more
        if dt <= threshold * period:
            return 0
        return max(0, int(round(dt / period)) - 1)

    def describe(self) -> dict[str, Any]:
        """Mode, negotiated format, node, serial and calibration, for session metadata."""
        info = self._info
        return {
            "plugin": "v4l2",
            "node": self._node or self.config.device,
            "by_id": list(info.by_id) if info else [],
            "model": info.model if info else None,
            "usb_ids": (f"{info.vendor_id:04x}:{info.product_id:04x}"
                        if info and info.vendor_id is not None and info.product_id is not None
                        else None),
            "usb_speed_mbps": info.usb_speed_mbps if info else None,
            "serial": self._serial,
            "mode": self._mode.name if self._mode else self.config.mode,
            "requested": {"width": self._size[0], "height": self._size[1],
                          "fps": self.config.fps, "fourcc": self.config.pixel_format},
            "negotiated": dict(self._negotiated),
            "layout": self.config.layout,
            "eye": self.config.eye,
            "eye_size": list(self._mode.eye_size) if self._mode and self.config.layout == "sbs"
            else list(self._size),
            "both_eyes": self.config.both_eyes,
            "calibration": self._calib.source if self._calib else None,
            "rectify": self._maps is not None,
            "timestamps": self.config.timestamps,
            "stamp_source": self._last_stamp_source or None,
            "stamp_offset_ns": self._offset_ns,
        }

    @property
    def calibration(self) -> zed.ZedCalibration | None:
        """The parsed calibration file, once open (``None`` without one)."""
        return self._calib

    @property
    def rectify_maps(self) -> zed.RectifyMaps | None:
        """The rectification maps in use (their ``p_left``/``p_right`` are the new projections)."""
        return self._maps


def _backend_name(cap: Any) -> str:
    try:
        return str(cap.getBackendName())
    except Exception:  # not every stand-in has it
        return "?"


# ==================================================================================================
# Replay
# ==================================================================================================

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")
INDEX_NAME = "frames.csv"


@dataclass(frozen=True)
class ReplayCameraConfig:
    """``camera: {plugin: replay, params: {...}}``.

    Attributes:
        path: a recorded session folder (``frames.csv`` + ``frames/``), its ``frames/`` folder or
            ``frames.csv``, a plain image folder (sorted by name), or a video file.
        pattern: for a plain image folder, a glob relative to ``path`` that picks the frames
            (``"*.jpg"``, ``"rgb/*.png"``); default every image file in the folder. A folder
            that mixes image kinds (colour JPEGs beside depth PNGs) without a pattern is
            replayed with a warning.
        fps: frame rate for an image folder without ``frames.csv`` (default 15) or to override a
            video's own rate.
        realtime: pace frames by their capture times (times ``1/speed``); false: as fast as the
            consumer takes them (every frame is delivered, none skipped).
        speed: playback speed factor in realtime mode.
        loop: start again at the end (else the camera is ``finished``).
        eye / layout / both_eyes: ``layout: auto`` splits frames whose size is a ZED
            side-by-side size (1344x376, 2560x720, ...) and keeps ``eye``.
        timestamps: ``replay`` stamps frames on ``ctx.clock``, starting when the consumer first
            asks for a frame and keeping the source's spacing (divided by ``speed``) and order,
            also with ``realtime: false`` (the stamps then run ahead of the clock); ``source``
            gives the recorded times themselves (clock ``host_mono`` of the recording for
            ``frames.csv``, ``file`` otherwise).
    """

    path: Path
    pattern: str | None = None
    fps: float | None = field(default=None, metadata={"gt": 0.0, "max": 10000.0})
    realtime: bool = True
    speed: float = field(default=1.0, metadata={"gt": 0.0, "max": 1000.0})
    loop: bool = False
    eye: Eye = "left"
    layout: Literal["auto", "sbs", "mono"] = "auto"
    both_eyes: bool = False
    timestamps: Literal["replay", "source"] = "replay"


DEFAULT_FOLDER_FPS = 15.0


def _natural_key(p: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


@dataclass(frozen=True)
class ReplayItem:
    """One frame of a replay source before it is read."""

    index: int
    t_src_ns: int
    file: Path | None = None


@dataclass(frozen=True)
class ReplayPlan:
    """What a replay path holds: its frames (images) or a video, and the source clock."""

    kind: Literal["images", "video"]
    path: Path
    items: tuple[ReplayItem, ...] = ()
    source_clock: str = "file"
    fps: float = DEFAULT_FOLDER_FPS
    index_file: Path | None = None


def read_frames_index(csv_path: Path) -> list[tuple[Path, int, dict[str, str]]]:
    """Read a session's ``frames.csv``: ``(image path, t_ns, other columns)`` per row.

    ``file`` is relative to the folder of ``frames.csv``; ``t_ns`` is the capture time on the
    clock named by the optional ``clock`` column (default ``host_mono`` of the recording host).
    A torn last line (the recorder was killed mid-write) is dropped with a warning.

    Raises:
        SessionError: no ``file``/``t_ns`` header, or a row (not the last) whose ``t_ns`` is not
            an integer.
    """
    try:
        with open(csv_path, newline="", encoding="utf-8", errors="replace") as fh:
            reader = csv.DictReader(fh)
            cols = reader.fieldnames or []
            if "file" not in cols or "t_ns" not in cols:
                raise SessionError(f"{csv_path}:1: expected columns file,t_ns, got "
                                   f"{','.join(cols) or 'nothing'}")
            rows = [(reader.line_num, row) for row in reader]
    except OSError as err:
        raise SessionError(f"{csv_path}: cannot read: {err}") from err
    except csv.Error as err:
        raise SessionError(f"{csv_path}: not a CSV file: {err}") from err
    out = []
    for i, (line, row) in enumerate(rows):
        name, t = (row.get("file") or "").strip(), (row.get("t_ns") or "").strip()
        if not name and not t:
            continue
        problem = "" if name else "empty file name"
        try:
            t_ns = int(t)
        except ValueError:
            problem = f"t_ns {t!r} is not an integer (nanoseconds)"
        if problem:
            if i == len(rows) - 1:
                log.warning("%s:%d: torn last line dropped (%s)", csv_path, line, problem)
                break
            raise SessionError(f"{csv_path}:{line}: {problem}")
        extra = {k: v for k, v in row.items() if k not in ("file", "t_ns") and k}
        out.append((csv_path.parent / name, t_ns, extra))
    return out


def plan_replay(path: str | Path, fps: float | None = None, *,
                pattern: str | None = None) -> ReplayPlan:
    """Work out what ``path`` holds (see :class:`ReplayCameraConfig`), without reading images.

    Raises:
        ConfigError: the path does not exist, holds no images, or ``pattern`` matches none.
        SessionError: a ``frames.csv`` that cannot be read.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise ConfigError(f"replay: {p} does not exist")
    if pattern is not None:
        return _plan_pattern(p, pattern, fps)
    index: Path | None = None
    folder: Path | None = None
    if p.is_file():
        if p.suffix.lower() == ".csv":
            index = p
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            folder = p.parent
        else:
            return ReplayPlan(kind="video", path=p, fps=fps or 0.0)
    else:
        for candidate in (p / INDEX_NAME, p.parent / INDEX_NAME):
            if candidate.is_file():
                index = candidate
                break
        folder = p
    if index is not None:
        rows = read_frames_index(index)
        if not rows:
            raise SessionError(f"{index}: no frames listed")
        if folder is not None and folder != index.parent:
            # a frames/ folder given with frames.csv above it: keep rows inside the folder
            inside = [r for r in rows if r[0].parent.resolve() == folder.resolve()]
            rows = inside or rows
        order = sorted(range(len(rows)), key=lambda i: rows[i][1])
        if order != list(range(len(rows))):
            log.warning("%s: rows are not in time order; replaying them sorted by t_ns", index)
        items = tuple(ReplayItem(i, rows[j][1], rows[j][0]) for i, j in enumerate(order))
        if fps is not None:
            log.info("%s: using the recorded capture times; fps %g is ignored", index, fps)
        clock = (rows[0][2].get("clock") or "").strip() or HOST_MONO
        return ReplayPlan(kind="images", path=p, items=items, source_clock=clock,
                          fps=_rate_of(items) or DEFAULT_FOLDER_FPS, index_file=index)
    assert folder is not None
    files = sorted((f for f in folder.iterdir() if f.is_file()
                    and f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files and (folder / "frames").is_dir():
        return plan_replay(folder / "frames", fps)
    if not files:
        raise ConfigError(f"replay: {folder} holds no images ({', '.join(IMAGE_SUFFIXES)}) "
                          f"and no {INDEX_NAME}")
    kinds = sorted({_suffix_kind(f) for f in files})
    if len(kinds) > 1:
        log.warning("replay: %s mixes %s files; every one is replayed as a frame (set "
                    "camera.params.pattern, e.g. '*%s', to pick the colour frames)", folder,
                    " and ".join(kinds), files[0].suffix)
    return _plan_files(folder, files, fps)


def _suffix_kind(f: Path) -> str:
    s = f.suffix.lower()
    return ".jpg" if s == ".jpeg" else ".tif" if s == ".tiff" else s


def _plan_files(folder: Path, files: list[Path], fps: float | None) -> ReplayPlan:
    rate = fps or DEFAULT_FOLDER_FPS
    items = tuple(ReplayItem(i, int(round(i * 1e9 / rate)), f) for i, f in enumerate(files))
    return ReplayPlan(kind="images", path=folder, items=items, source_clock="file", fps=rate)


def _plan_pattern(p: Path, pattern: str, fps: float | None) -> ReplayPlan:
    """The image files under folder ``p`` that the glob ``pattern`` matches, in name order."""
    if not p.is_dir():
        raise ConfigError(f"replay: pattern {pattern!r} needs a folder, and {p} is not one")
    if Path(pattern).is_absolute() or ".." in Path(pattern).parts:
        raise ConfigError(f"replay: pattern {pattern!r} must be relative to {p}")
    files = sorted((f for f in p.glob(pattern) if f.is_file()
                    and f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files:
        raise ConfigError(f"replay: pattern {pattern!r} matches no image files in {p}")
    return _plan_files(p, files, fps)


def encoded_format(data: bytes) -> str | None:
    """``"jpeg"`` or ``"png"`` (8 bits per channel) when ``data`` is such a file, else None."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 25 and data[24] == 8:
        return "png"
    return None


def _read_image_file(path: Path) -> tuple[np.ndarray | None, dict[str, Any]]:
    """A frame file as BGR (``None`` when unreadable) and, for a JPEG or 8-bit PNG, its bytes
    (``source_bytes``/``source_format``: the recorder stores them as they are)."""
    try:
        data = path.read_bytes()
    except OSError:
        return None, {}
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    kind = encoded_format(data) if img is not None else None
    return img, ({"source_bytes": data, "source_format": kind} if kind else {})


def _rate_of(items: tuple[ReplayItem, ...]) -> float | None:
    if len(items) < 2:
        return None
    span = items[-1].t_src_ns - items[0].t_src_ns
    return (len(items) - 1) * 1e9 / span if span > 0 else None


class ReplayCamera(ThreadedCamera):
    """Replays an image folder, a recorded session's frames or a video as a camera.

    Args:
        config: the params.
        ctx: the device context (frames are stamped on its clock in ``replay`` timestamps).
    """

    Config = ReplayCameraConfig

    def __init__(self, config: ReplayCameraConfig, ctx: Any) -> None:
        super().__init__(ctx)
        self.config = config
        self._lockstep = not config.realtime
        self._plan: ReplayPlan | None = None
        self._iter: Iterator[tuple[np.ndarray | None, int, dict[str, Any]]] | None = None
        self._video: Any = None
        self._t0_replay = 0
        self._t0_src: int | None = None
        self._loop_n = 0
        self._loop_span_ns = 0
        self._pending_lost = 0
        self._count = 0
        self._asked = threading.Event()
        self._started = False
        self._last_stamp: int | None = None

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """As :meth:`ThreadedCamera.latest`; the first call starts the replay's time line."""
        self._asked.set()
        return super().latest(timeout_s, newer_than=newer_than)

    def _wait_first_request(self) -> bool:
        """Hold the first frame until a consumer asks for one; True when stopped first."""
        while not self._asked.is_set():
            if self._stop.is_set():
                return True
            if self.clock.is_virtual:
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS)
            else:
                self._stop.wait(0.01)
        return self._stop.is_set()

    def _connect(self) -> None:
        self._plan = plan_replay(self.config.path, self.config.fps, pattern=self.config.pattern)
        if self._plan.kind == "video":
            self._open_video()
        self._t0_replay = self.clock.now_ns()
        self._t0_src = None
        self._loop_n = 0
        self._started = False
        self._last_stamp = None
        self._iter = self._frames()

    def _open_video(self) -> None:
        assert self._plan is not None
        cap = cv2.VideoCapture(str(self._plan.path))
        if not cap.isOpened():
            cap.release()
            raise ConfigError(f"replay: {self._plan.path} is not a video OpenCV can read "
                              f"(and not an image folder or frames.csv)")
        fps = self.config.fps or float(cap.get(cv2.CAP_PROP_FPS)) or DEFAULT_FOLDER_FPS
        self._plan = dataclasses.replace(self._plan, fps=fps)
        self._video = cap

    def _disconnect(self) -> None:
        cap, self._video = self._video, None
        if cap is not None:
            cap.release()

    def _frames(self) -> Iterator[tuple[np.ndarray | None, int, dict[str, Any]]]:
        """(BGR image or None when unreadable, source time ns, meta) per frame, one pass."""
        plan = self._plan
        assert plan is not None
        if plan.kind == "images":
            for item in plan.items:
                assert item.file is not None
                img, meta = _read_image_file(item.file)
                yield img, item.t_src_ns, {"file": str(item.file), "index": item.index, **meta}
            return
        cap = self._video
        i = 0
        last_pos = -1.0
        while True:
            ok, img = cap.read()
            if not ok:
                return
            pos = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            if self.config.fps is None and (i == 0 or pos > last_pos):  # container times
                t_src = int(round(pos * 1e6))
            else:
                t_src = int(round(i * 1e9 / plan.fps))
            last_pos = pos
            yield img, t_src, {"file": str(plan.path), "index": i}
            i += 1

    def _restart(self) -> bool:
        """Begin the next loop; False when not looping."""
        if not self.config.loop or self._count == 0:
            return False
        plan = self._plan
        assert plan is not None
        if plan.kind == "video":
            self._disconnect()
            self._open_video()
        self._loop_n += 1
        self._iter = self._frames()
        return True

    def _capture(self) -> Captured | None:
        plan = self._plan
        assert plan is not None and self._iter is not None
        while True:
            if self._stop.is_set():
                return None
            try:
                img, t_src, meta = next(self._iter)
            except StopIteration:
                if not self._restart():
                    return None
                continue
            if self._t0_src is None:
                self._t0_src = t_src
            if self._loop_n == 0:
                self._loop_span_ns = max(self._loop_span_ns, t_src - self._t0_src
                                         + int(round(1e9 / plan.fps)))
            rel = t_src - self._t0_src + self._loop_n * self._loop_span_ns
            if img is None:
                self._pending_lost += 1
                log.warning("replay: cannot read %s; skipped", meta.get("file"))
                continue
            if not self._started:
                if self._wait_first_request():
                    return None
                self._started = True
                self._t0_replay = self.clock.now_ns() - int(round(rel / self.config.speed))
            self._count += 1
            due = self._t0_replay + int(round(rel / self.config.speed))
            if self.config.realtime and self._sleep_until(due):
                return None
            # replay stamps keep the source's spacing and order in both modes (without
            # realtime they run ahead of the clock): never the time the frame was read
            t_ns = self._t0_src + rel if self.config.timestamps == "source" else due
            if self._last_stamp is not None and t_ns <= self._last_stamp:
                t_ns = self._last_stamp + 1  # a source time that steps back keeps the order
            self._last_stamp = t_ns
            image, right = self._split(img)
            if image is not img:  # a side-by-side frame was split: the file is not this image
                meta.pop("source_bytes", None)
                meta.pop("source_format", None)
            lost, self._pending_lost = self._pending_lost, 0
            meta.update(source_t_ns=t_src, source_clock=plan.source_clock, loop=self._loop_n)
            return Captured(image=image, t_ns=t_ns, stamp_source="file", right=right,
                            dropped_before=lost, meta=meta)

    def _split(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        cfg = self.config
        h, w = img.shape[:2]
        sbs = cfg.layout == "sbs" or (cfg.layout == "auto"
                                      and zed.mode_for_sbs_size(w, h) is not None)
        if not sbs:
            return img, None
        left, right = zed.split_sbs(img)
        chosen = left if cfg.eye == "left" else right
        return np.ascontiguousarray(chosen), (np.ascontiguousarray(right) if cfg.both_eyes
                                              else None)

    def _frame_clock(self) -> str:
        if self.config.timestamps == "source" and self._plan is not None:
            return self._plan.source_clock
        return self.clock.name

    def __len__(self) -> int:
        """Frames in one pass (0 for a video until opened; then the container's count)."""
        if self._plan is None:
            return 0
        if self._plan.kind == "images":
            return len(self._plan.items)
        return int(self._video.get(cv2.CAP_PROP_FRAME_COUNT)) if self._video is not None else 0

    def describe(self) -> dict[str, Any]:
        plan = self._plan
        return {
            "plugin": "replay",
            "path": str(self.config.path),
            "source": plan.kind if plan else None,
            "index": str(plan.index_file) if plan and plan.index_file else None,
            "frames": len(self),
            "fps": plan.fps if plan else self.config.fps,
            "realtime": self.config.realtime,
            "speed": self.config.speed,
            "loop": self.config.loop,
            "eye": self.config.eye,
            "layout": self.config.layout,
            "timestamps": self.config.timestamps,
            "source_clock": plan.source_clock if plan else None,
        }
