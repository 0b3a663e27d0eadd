"""Find V4L2 cameras, and the ZED among them, from sysfs (no device is opened).

Each ``/sys/class/video4linux/videoN`` has ``name`` and ``index`` (0 for the capture node of
a UVC function, 1 for its metadata node) and a ``device`` link to the USB interface; the USB
device directory above it holds ``idVendor``, ``idProduct``, ``serial``, ``product``,
``manufacturer`` and ``speed`` (Mbit/s: ``480`` is USB 2, ``5000`` or more USB 3). The roots are
arguments so tests can build a fake tree in a temporary folder.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

from youbotloc.drivers.camera.zed import ZED_PRODUCTS, ZED_VENDOR_ID

log = logging.getLogger(__name__)

SYSFS_ROOT = Path("/sys")
DEV_ROOT = Path("/dev")


@dataclass(frozen=True)
class VideoDevice:
    """One ``/dev/videoN`` node as sysfs describes it.

    Attributes:
        node: the device node, e.g. ``/dev/video0``.
        number: ``N`` of ``videoN``.
        name: the V4L2 name (``ZED 2``, ``HD Pro Webcam C920``...).
        function_index: 0 for the capture node of a UVC function, 1 for its metadata node.
        vendor_id / product_id: USB ids (``None`` when not a USB device).
        serial: the USB serial string (a ZED's is its calibration serial).
        usb_speed_mbps: negotiated USB speed; 480 = USB 2.
        model: ``ZED``, ``ZED-M``, ``ZED 2``, ``ZED 2i`` for a Stereolabs camera, else ``None``.
        by_id: the ``/dev/v4l/by-id`` links that point at this node.
    """

    node: str
    number: int
    name: str
    function_index: int
    vendor_id: int | None
    product_id: int | None
    serial: str | None
    usb_speed_mbps: float | None
    model: str | None
    product: str | None = None
    by_id: tuple[str, ...] = ()

    @property
    def is_zed(self) -> bool:
        return self.model is not None

    @property
    def is_capture_node(self) -> bool:
        """False for the metadata node a UVC camera also exposes."""
        return self.function_index == 0

    @property
    def usb3(self) -> bool | None:
        """True on USB 3 (needed for every ZED mode above VGA), ``None`` when unknown."""
        if self.usb_speed_mbps is None:
            return None
        return self.usb_speed_mbps >= 5000

    def describe(self) -> str:
        """One line for ``doctor``."""
        ids = (f"{self.vendor_id:04x}:{self.product_id:04x}"
               if self.vendor_id is not None and self.product_id is not None else "no USB ids")
        parts = [self.node, repr(self.name), ids]
        if self.model:
            parts.append(self.model)
        if self.serial:
            parts.append(f"serial {self.serial}")
        if self.usb_speed_mbps is not None:
            parts.append(f"USB {'3' if self.usb3 else '2'} ({self.usb_speed_mbps:g} Mbit/s)")
        if not self.is_capture_node:
            parts.append("metadata node")
        return ", ".join(parts)


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


def _hex(text: str | None) -> int | None:
    if not text:
        return None
    try:
        return int(text, 16)
    except ValueError:
        return None


def _usb_dir(video_dir: Path) -> Path | None:
    """The USB device directory (the one with ``idVendor``) above ``videoN/device``."""
    dev = video_dir / "device"
    if not dev.exists():
        return None
    here = Path(os.path.realpath(dev))
    for _ in range(4):
        if (here / "idVendor").is_file():
            return here
        if here.parent == here:
            break
        here = here.parent
    return None


def _by_id_links(dev_root: Path) -> dict[str, list[str]]:
    """node path (under ``dev_root``) -> the by-id links pointing at it."""
    out: dict[str, list[str]] = {}
    folder = dev_root / "v4l" / "by-id"
    try:
        entries = sorted(folder.iterdir())
    except OSError:
        return out
    for link in entries:
        target = Path(os.path.realpath(link)).name
        out.setdefault(target, []).append(str(link))
    return out


_VIDEO_RE = re.compile(r"^video(\d+)$")


def scan(sysfs_root: str | Path = SYSFS_ROOT, dev_root: str | Path = DEV_ROOT) -> list[VideoDevice]:
    """Every V4L2 video node, sorted by number (an empty list when sysfs has none).

    Args:
        sysfs_root: the sysfs mount (``/sys``).
        dev_root: the device folder (``/dev``) whose ``v4l/by-id`` links are reported and under
            which the nodes are named.
    """
    sysfs_root, dev_root = Path(sysfs_root), Path(dev_root)
    base = sysfs_root / "class" / "video4linux"
    try:
        entries = list(base.iterdir())
    except OSError:
        return []
    links = _by_id_links(dev_root)
    out = []
    for entry in entries:
        m = _VIDEO_RE.match(entry.name)
        if not m:
            continue
        usb = _usb_dir(entry)
        vid = _hex(_read(usb / "idVendor")) if usb else None
        pid = _hex(_read(usb / "idProduct")) if usb else None
        speed_text = _read(usb / "speed") if usb else None
        try:
            speed = float(speed_text) if speed_text else None
        except ValueError:
            speed = None
        index_text = _read(entry / "index")
        model = ZED_PRODUCTS.get(pid or -1) if vid == ZED_VENDOR_ID else None
        out.append(VideoDevice(
            node=str(dev_root / entry.name),
            number=int(m.group(1)),
            name=_read(entry / "name") or entry.name,
            function_index=int(index_text) if index_text and index_text.isdigit() else 0,
            vendor_id=vid,
            product_id=pid,
            serial=(_read(usb / "serial") or None) if usb else None,
            usb_speed_mbps=speed,
            model=model,
            product=_read(usb / "product") if usb else None,
            by_id=tuple(links.get(entry.name, ())),
        ))
    out.sort(key=lambda d: d.number)
    return out


def find_zeds(sysfs_root: str | Path = SYSFS_ROOT,
              dev_root: str | Path = DEV_ROOT) -> list[VideoDevice]:
    """The capture nodes of every Stereolabs camera, lowest node first."""
    return [d for d in scan(sysfs_root, dev_root) if d.is_zed and d.is_capture_node]


def find_zed(sysfs_root: str | Path = SYSFS_ROOT, dev_root: str | Path = DEV_ROOT,
             serial: str | None = None) -> VideoDevice | None:
    """The first ZED capture node (with that ``serial`` if given), or ``None``."""
    for d in find_zeds(sysfs_root, dev_root):
        if serial is None or d.serial == serial:
            return d
    return None


def info_for_node(node: str, sysfs_root: str | Path = SYSFS_ROOT,
                  dev_root: str | Path = DEV_ROOT) -> VideoDevice | None:
    """What sysfs says about ``node`` (a ``/dev/videoN`` path or a by-id link), or ``None``."""
    name = Path(os.path.realpath(node)).name
    for d in scan(sysfs_root, dev_root):
        if Path(d.node).name == name:
            return d
    return None
