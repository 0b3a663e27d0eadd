"""The ZED over V4L2 (``camera.plugin: v4l2``): one side-by-side UVC stream split into the two
eyes, optionally rectified.

Capture times come from the V4L2 buffer timestamp (``CAP_PROP_POS_MSEC``: ``CLOCK_MONOTONIC``
at start of exposure) when the backend gives a plausible one (``stamp_source="v4l2_buffer"``),
else from the host clock right after the dequeue (``"dequeue"``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import cv2
import numpy as np

from youbotloc.clock import HOST_MONO, Clock, MonotonicClock, s_to_ns
from youbotloc.drivers.camera import discovery, zed
from youbotloc.drivers.camera import doctor as camera_doctor
from youbotloc.drivers.camera.base import Captured, Eye, ThreadedCamera
from youbotloc.errors import DeviceIOError, DeviceStatusError, PermissionDeniedError, ProtocolError
from youbotloc.registry import DeviceContext

if TYPE_CHECKING:
    from youbotloc.config import Config as Setup
    from youbotloc.config import PluginSpec
    from youbotloc.doctor import Check

log = logging.getLogger(__name__)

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
        right_every: with ``both_eyes``, the right eye of every Nth frame only (1: every
            frame); the others have ``Frame.right = None`` and cost no conversion or
            rectification of it.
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
    right_every: int = field(default=1, metadata={"min": 1, "max": 1000})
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
        if self.right_every != 1 and not self.both_eyes:
            raise ValueError("right_every needs both_eyes: true")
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
    #: it needs a V4L2 capture device: the doctor's "cameras found" leaves a missing one to
    #: :meth:`doctor_checks`
    uses_v4l2_device: ClassVar[bool] = True

    def __init__(self, config: V4l2CameraConfig, ctx: DeviceContext, *,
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
        self._decoded = 0  # frames decoded, across reconnects (right_every counts them)

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        """A capture device at all, the configured node (or the ZED by its USB ids), its
        permissions, USB speed against the mode, the calibration file. Nothing is opened."""
        return camera_doctor.v4l2_checks(cls, kind, spec, cfg)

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
            both = cfg.both_eyes and self._decoded % cfg.right_every == 0
            try:
                image, right = zed.decode_eyes(
                    np.asarray(buf), width=w, height=h, pixel_format=cfg.pixel_format,
                    sbs=cfg.layout == "sbs", eye=cfg.eye, both=both)
            except ProtocolError as err:
                lost += 1
                with self._cond:
                    self._stats.decode_errors += 1
                log.warning("camera %s: dropped a frame: %s", self._node, err)
                continue
            self._decoded += 1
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
            "right_every": self.config.right_every,
            "calibration": self._calib.source if self._calib else None,
            "rectify": self._maps is not None,
            "timestamps": self.config.timestamps,
            "stamp_source": self._last_stamp_source or None,
            "stamp_offset_ns": self._offset_ns,
            **self._rectified_geometry(),
        }

    def _rectified_geometry(self) -> dict[str, Any]:
        """With rectification: ``intrinsics`` (pixels of the chosen eye as rectified) and the
        stereo ``baseline_m`` of the calibration; nothing otherwise (unrectified frames are
        distorted, so no pinhole intrinsics describe them)."""
        maps, calib = self._maps, self._calib
        if maps is None or calib is None or self._mode is None:
            return {}
        p = maps.p_right if self.config.eye == "right" else maps.p_left
        w, h = maps.size
        return {"intrinsics": {"fx": float(p[0, 0]), "fy": float(p[1, 1]),
                               "cx": float(p[0, 2]), "cy": float(p[1, 2]),
                               "width": w, "height": h},
                "baseline_m": calib.for_mode(self._mode).baseline_m}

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
