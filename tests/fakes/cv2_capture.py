"""A fake of OpenCV's V4L2 capture backend serving a fake ZED, and a fake sysfs tree.

It models what the real stack does (see ``youbot-hardware.md`` section 5):

* the device offers a set of side-by-side sizes and frame rates (only VGA on USB 2) and YUYV
  (optionally MJPG); a size takes effect only once **both** width and height were set, and a
  size or fps it does not offer is adjusted to the nearest one it has (like ``VIDIOC_S_FMT`` /
  ``VIDIOC_S_PARM``): the set "succeeds" and only reading back shows the difference;
* a pixel format the device lacks leaves the old one;
* ``CAP_PROP_BUFFERSIZE`` accepts 1..10; the device fills at most that many buffers and drops
  new frames while they are all full; ``read()`` hands out the oldest filled buffer (stale
  frames when the reader is slow);
* ``CAP_PROP_POS_MSEC`` is the ``CLOCK_MONOTONIC`` time (ms, float) of the last dequeued buffer,
  0 before the first read (or always, for a backend without buffer timestamps);
* ``CAP_PROP_CONVERT_RGB = 0`` gives the raw buffer as ``1 x bytesused`` uint8; 1 gives BGR;
* after an unplug every ``read()`` of an open capture fails for good; opening the node fails
  while unplugged; after a replug (maybe on another node) a new open works.

Frames arrive at the configured period plus bounded jitter, on an injected clock (a
``VirtualClock`` in tests). Each frame's left half has luma ``LEFT_Y`` and the right half
``RIGHT_Y``; the first 8 luma bytes of the left eye hold the frame number. A device made with
``content`` (side-by-side BGR images, for benchmarks that need a camera-like JPEG cost) serves
those images in turn instead, converted to YUYV once, with the frame number in the same bytes.
"""

from __future__ import annotations

import os
import random
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from youbotloc.clock import Clock
from youbotloc.drivers.camera.zed import bgr_to_yuyv

LEFT_Y = 60
RIGHT_Y = 200

VGA = (1344, 376)
HD720 = (2560, 720)
HD1080 = (3840, 1080)
HD2K = (4416, 1242)

#: SBS size -> frame rates, as a ZED on USB 3 offers them.
ZED_USB3_MODES: dict[tuple[int, int], tuple[int, ...]] = {
    HD2K: (15,), HD1080: (15, 30), HD720: (15, 30, 60), VGA: (15, 30, 60, 100),
}
ZED_USB2_MODES: dict[tuple[int, int], tuple[int, ...]] = {VGA: (15, 30, 60, 100)}


def _fourcc(text: str) -> int:
    return int(cv2.VideoWriter.fourcc(*text))


def _fourcc_text(code: float) -> str:
    v = int(code)
    return "".join(chr((v >> (8 * i)) & 0xFF) for i in range(4))


@dataclass
class Handed:
    """One frame ``read()`` handed out: its number and buffer time."""

    k: int
    t_ns: int
    width: int
    height: int


class FakeZed:
    """The device: its modes, its frame timeline, and faults to inject.

    Args:
        clock: the clock standing in for ``CLOCK_MONOTONIC``.
        usb3: False limits it to VGA, like a ZED on a USB 2 port.
        modes: SBS size -> frame rates (default: the ZED's, per ``usb3``).
        formats: pixel formats offered.
        timestamps: whether the backend reports buffer timestamps.
        jitter_ns: each frame arrives up to this much after its nominal time.
        serial: the USB serial.
        content: side-by-side BGR images to serve in turn (each ``(h, w, 3)`` of one SBS size)
            instead of the flat eyes; converted to YUYV once, here.
    """

    def __init__(self, clock: Clock, *, usb3: bool = True,
                 modes: dict[tuple[int, int], tuple[int, ...]] | None = None,
                 formats: tuple[str, ...] = ("YUYV",), timestamps: bool = True,
                 jitter_ns: int = 0, seed: int = 1, serial: str = "12345",
                 content: Sequence[np.ndarray] = ()) -> None:
        self.clock = clock
        self.modes = dict(modes or (ZED_USB3_MODES if usb3 else ZED_USB2_MODES))
        self.formats = formats
        self.timestamps = timestamps
        self.stamp_offset_ns = 0          # buffer times on another clock (old kernels: realtime)
        self.jitter_ns = jitter_ns
        self.rng = random.Random(seed)
        self.serial = serial
        self.connected = True
        self.generation = 0
        self.size = VGA if VGA in self.modes else next(iter(self.modes))
        self.fps = max(self.modes[self.size])
        self.fourcc = formats[0]
        self.lose: set[int] = set()       # frames never delivered (USB loss)
        self.repeat: set[int] = set()     # frames whose buffer is handed out twice
        self.short: set[int] = set()      # frames delivered with too few bytes
        self.fail_reads = 0               # next N reads fail (transient)
        # every frame read() handed out, in order; a long benchmark keeps only the newest
        # (handed = deque(maxlen=N)) and counts them all in handed_total
        self.handed: deque[Handed] = deque()
        self.handed_total = 0
        self.device_dropped = 0           # frames lost because every buffer was full
        self.opens = 0
        self._cache: dict[tuple[int, int], np.ndarray] = {}
        self._content: dict[tuple[int, int], list[np.ndarray]] = {}
        for img in content:
            h, w = img.shape[:2]
            self._content.setdefault((w, h), []).append(bgr_to_yuyv(img))

    # --- faults ------------------------------------------------------------------------------
    def unplug(self) -> None:
        self.connected = False
        self.generation += 1

    def replug(self) -> None:
        self.connected = True

    # --- negotiation -------------------------------------------------------------------------
    def negotiate_size(self, w: int, h: int) -> tuple[int, int]:
        if (w, h) in self.modes:
            return (w, h)
        return min(self.modes, key=lambda s: abs(s[0] * s[1] - w * h))

    def negotiate_fps(self, fps: float) -> int:
        offered = self.modes[self.size]
        return min(offered, key=lambda f: (abs(f - fps), -f))

    # --- content -----------------------------------------------------------------------------
    def yuyv(self, k: int, size: tuple[int, int]) -> np.ndarray:
        w, h = size
        pool = self._content.get(size)
        if pool:
            out = pool[k % len(pool)].copy()
            out[0, :8, 0] = [(k >> (4 * i)) & 0xF for i in range(8)]
            return out
        base = self._cache.get(size)
        if base is None:
            base = np.empty((h, w, 2), np.uint8)
            base[:, :, 1] = 128
            base[:, : w // 2, 0] = LEFT_Y
            base[:, w // 2:, 0] = RIGHT_Y
            self._cache[size] = base
        out = base.copy()
        out[0, :8, 0] = [(k >> (4 * i)) & 0xF for i in range(8)]
        return out


class FakeV4l2:
    """The kernel side: device nodes and the devices behind them.

    ``capture`` is the ``capture_factory`` to hand the driver (``cv2.VideoCapture``'s
    signature).
    """

    def __init__(self) -> None:
        self.nodes: dict[str, FakeZed] = {}
        self.captures: list[FakeVideoCapture] = []
        self.busy: set[str] = set()

    def plug(self, node: str, dev: FakeZed, *aliases: str) -> None:
        """Plug ``dev`` in as ``node`` (and ``aliases``, e.g. the same node under a fake /dev);
        a device plugged again moves to the new node."""
        for n, d in list(self.nodes.items()):
            if d is dev:
                del self.nodes[n]
        for n in (node, *aliases):
            self.nodes[n] = dev
        dev.replug()

    def unplug(self, dev: FakeZed) -> None:
        for n, d in list(self.nodes.items()):
            if d is dev:
                del self.nodes[n]
        dev.unplug()

    def capture(self, target: Any, api: int | None = None) -> FakeVideoCapture:
        node = f"/dev/video{target}" if isinstance(target, int) else str(target)
        dev = self.nodes.get(node)
        cap = FakeVideoCapture(dev if (dev and dev.connected and node not in self.busy)
                               else None, api)
        self.captures.append(cap)
        return cap


class FakeVideoCapture:
    """``cv2.VideoCapture`` on the V4L2 backend, over a :class:`FakeZed`."""

    def __init__(self, dev: FakeZed | None, api: int | None) -> None:
        self.dev = dev
        self.api = api
        self.released = False
        self._gen = dev.generation if dev else -1
        self._w_set: int | None = None
        self._h_set: int | None = None
        self.convert_rgb = 1
        self.buffers = 4
        self.pos_msec = 0.0
        self._queue: list[tuple[int, int]] = []
        self._next_k = 0
        self._t0: int | None = None
        self._next_t: int | None = None
        self._repeat_pending: tuple[int, int] | None = None
        if dev:
            dev.opens += 1

    # --- cv2.VideoCapture interface ----------------------------------------------------------
    def isOpened(self) -> bool:  # OpenCV name
        return self.dev is not None and not self.released

    def getBackendName(self) -> str:  # OpenCV name
        return "V4L2"

    def release(self) -> None:
        self.released = True

    def _reset(self) -> None:  # v4l2_reset(): stream restarts
        self._queue.clear()
        self._t0 = None
        self._next_t = None

    def set(self, prop: int, value: float) -> bool:
        dev = self.dev
        if dev is None or self.released:
            return False
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            self._w_set = int(value)
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            self._h_set = int(value)
        elif prop == cv2.CAP_PROP_FOURCC:
            text = _fourcc_text(value)
            if text in dev.formats:
                dev.fourcc = text
            self._reset()
            return True
        elif prop == cv2.CAP_PROP_FPS:
            dev.fps = dev.negotiate_fps(value)
            self._reset()
            return True
        elif prop == cv2.CAP_PROP_BUFFERSIZE:
            if not 1 <= int(value) <= 10:
                return False
            self.buffers = int(value)
            self._reset()
            return True
        elif prop == cv2.CAP_PROP_CONVERT_RGB:
            self.convert_rgb = int(value)
            return True
        else:
            return False
        if self._w_set is not None and self._h_set is not None:
            dev.size = dev.negotiate_size(self._w_set, self._h_set)
            if dev.fps not in dev.modes[dev.size]:
                dev.fps = dev.negotiate_fps(dev.fps)
            self._w_set = self._h_set = None
            self._reset()
        return True

    def get(self, prop: int) -> float:
        dev = self.dev
        if dev is None:
            return 0.0
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(dev.size[0])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(dev.size[1])
        if prop == cv2.CAP_PROP_FPS:
            return float(dev.fps)
        if prop == cv2.CAP_PROP_FOURCC:
            return float(_fourcc(dev.fourcc))
        if prop == cv2.CAP_PROP_BUFFERSIZE:
            return float(self.buffers)
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            return float(self.convert_rgb)
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.pos_msec if dev.timestamps else 0.0
        return 0.0

    def _frame_time(self, k: int) -> int:
        dev = self.dev
        assert dev is not None and self._t0 is not None
        period = 1_000_000_000 // dev.fps
        jitter = dev.rng.randrange(dev.jitter_ns + 1) if dev.jitter_ns else 0
        return self._t0 + k * period + jitter

    def _due(self) -> int:
        """When the next frame is complete."""
        if self._next_t is None:
            self._next_t = self._frame_time(self._next_k)
        return self._next_t

    def _fill(self, now: int) -> None:
        """Produce every frame due by ``now`` into the free buffers; drop the rest."""
        dev = self.dev
        assert dev is not None
        while self._due() <= now:
            k, t = self._next_k, self._due()
            self._next_k += 1
            self._next_t = None
            if k in dev.lose:
                continue
            if len(self._queue) >= self.buffers:
                dev.device_dropped += 1
                continue
            self._queue.append((k, t))

    def read(self) -> tuple[bool, np.ndarray | None]:
        dev = self.dev
        if dev is None or self.released or not dev.connected or dev.generation != self._gen:
            return False, None
        if dev.fail_reads > 0:
            dev.fail_reads -= 1
            return False, None
        if self._repeat_pending is not None:
            k, t = self._repeat_pending
            self._repeat_pending = None
        else:
            clock = dev.clock
            if self._t0 is None:
                self._t0 = clock.now_ns() + 1_000_000
                self._next_k = 0
            self._fill(clock.now_ns())
            while not self._queue:
                clock.sleep_until_ns(self._due())
                if not dev.connected or dev.generation != self._gen:
                    return False, None
                self._fill(clock.now_ns())
            k, t = self._queue.pop(0)
            if k in dev.repeat:
                self._repeat_pending = (k, t)
        self.pos_msec = (t + dev.stamp_offset_ns) / 1e6
        dev.handed.append(Handed(k, t, *dev.size))
        dev.handed_total += 1
        raw = dev.yuyv(k, dev.size)
        if dev.fourcc == "MJPG":
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(raw, cv2.COLOR_YUV2BGR_YUYV))
            assert ok
            if self.convert_rgb:
                return True, cv2.imdecode(jpg, cv2.IMREAD_COLOR)
            return True, jpg.reshape(1, -1)
        if self.convert_rgb:
            return True, cv2.cvtColor(raw, cv2.COLOR_YUV2BGR_YUYV)
        flat = raw.reshape(1, -1)
        if k in dev.short:
            flat = flat[:, : flat.shape[1] // 2].copy()
        return True, flat


# --- sysfs ----------------------------------------------------------------------------------------

ZED_BY_ID = "usb-Stereolabs_ZED_2_12345-video-index0"

@dataclass
class SysfsVideo:
    """One ``videoN`` node for :func:`make_sysfs`."""

    number: int
    name: str = "ZED 2"
    vendor: int | None = 0x2B03
    product: int | None = 0xF780
    serial: str = "12345"
    speed: str = "5000"
    index: int = 0
    usb_port: str = "1-2"
    by_id: list[str] = field(default_factory=list)


def make_sysfs(root: Path, videos: list[SysfsVideo]) -> tuple[Path, Path]:
    """Build ``root/sys`` and ``root/dev`` the way the kernel lays them out; returns both."""
    sys_root, dev_root = root / "sys", root / "dev"
    (sys_root / "class" / "video4linux").mkdir(parents=True, exist_ok=True)
    (dev_root / "v4l" / "by-id").mkdir(parents=True, exist_ok=True)
    for v in videos:
        if v.vendor is not None:
            usb = sys_root / "devices" / "pci0000:00" / "0000:00:14.0" / "usb1" / v.usb_port
            usb.mkdir(parents=True, exist_ok=True)
            (usb / "idVendor").write_text(f"{v.vendor:04x}\n")
            (usb / "idProduct").write_text(f"{v.product or 0:04x}\n")
            (usb / "serial").write_text(v.serial + "\n")
            (usb / "product").write_text(v.name + "\n")
            (usb / "speed").write_text(v.speed + "\n")
            iface = usb / f"{v.usb_port}:1.0"
        else:
            iface = sys_root / "devices" / "platform" / f"vivid.{v.number}"
        iface.mkdir(parents=True, exist_ok=True)
        vdir = iface / "video4linux" / f"video{v.number}"
        vdir.mkdir(parents=True, exist_ok=True)
        (vdir / "name").write_text(v.name + "\n")
        (vdir / "index").write_text(f"{v.index}\n")
        os.symlink(os.path.relpath(iface, vdir), vdir / "device")
        cls = sys_root / "class" / "video4linux" / f"video{v.number}"
        os.symlink(os.path.relpath(vdir, cls.parent), cls)
        (dev_root / f"video{v.number}").write_text("")
        for link in v.by_id:
            os.symlink(f"../../video{v.number}", dev_root / "v4l" / "by-id" / link)
    return sys_root, dev_root


# A ZED 2 calibration file as Stereolabs ships it (values shortened, layout kept).
SAMPLE_CONF = """\
[LEFT_CAM_2K]
fx=1066.4
fy=1066.1
cx=1119.9
cy=630.5
k1=-0.0563
k2=0.0301
p1=0.0002
p2=-0.0001
k3=-0.0115

[RIGHT_CAM_2K]
fx=1067.1
fy=1066.8
cx=1117.2
cy=637.7
k1=-0.0551
k2=0.0288
p1=0.0001
p2=0.0003
k3=-0.0109

[LEFT_CAM_HD]
fx=533.2
fy=533.05
cx=652.95
cy=363.25
k1=-0.0563
k2=0.0301
p1=0.0002
p2=-0.0001
k3=-0.0115

[RIGHT_CAM_HD]
fx=533.55
fy=533.4
cx=651.6
cy=366.85
k1=-0.0551
k2=0.0288
p1=0.0001
p2=0.0003
k3=-0.0109

[LEFT_CAM_VGA]
fx=266.6
fy=266.525
cx=333.475
cy=186.625
k1=-0.0563
k2=0.0301
p1=0.0002
p2=-0.0001
k3=-0.0115

[RIGHT_CAM_VGA]
fx=266.775
fy=266.7
cx=332.8
cy=188.425
k1=-0.0551
k2=0.0288
p1=0.0001
p2=0.0003
k3=-0.0109

[STEREO]
Baseline=119.907
TY_2K=0.0421
TZ_2K=-0.3211
CV_2K=0.0061
RX_2K=0.0022
RZ_2K=-0.0012
TY_HD=0.0421
TZ_HD=-0.3211
CV_HD=0.0061
RX_HD=0.0022
RZ_HD=-0.0012
TY_VGA=0.0421
TZ_VGA=-0.3211
CV_VGA=0.0061
RX_VGA=0.0022
RZ_VGA=-0.0012

[MISC]
Sensor_ID=1
"""


def plug_zed(root: Path, clock: Clock, **zed: Any) -> tuple[FakeV4l2, FakeZed, Path, Path]:
    """A fake ZED 2 (USB 3, serial 12345) on a fake V4L2 bus as ``/dev/video0`` and as
    ``video0`` of a sysfs tree made under ``root``: ``(bus, device, sys_root, dev_root)``.
    ``zed`` goes to :class:`FakeZed`. The driver opens it with ``device: /dev/video0``,
    ``capture_factory=bus.capture``, ``sysfs_root`` and ``dev_root``."""
    sys_root, dev_root = make_sysfs(root, [SysfsVideo(0, by_id=[ZED_BY_ID])])
    bus = FakeV4l2()
    dev = FakeZed(clock, **zed)
    bus.plug("/dev/video0", dev, str(dev_root / "video0"))
    return bus, dev, sys_root, dev_root
