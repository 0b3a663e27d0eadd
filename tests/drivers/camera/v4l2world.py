"""The V4L2 test world: a fake ZED on the fake V4L2 bus in virtual time, and helpers."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tests.fakes.cv2_capture import (
    FakeV4l2,
    FakeZed,
    SysfsVideo,
    make_sysfs,
    plug_zed,
)
from youbotloc.clock import VirtualClock
from youbotloc.config import parse_mapping
from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
from youbotloc.interfaces import Camera
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame

LEFT_BGR = 51    # luma 60 through BT.601 studio range
RIGHT_BGR = 214  # luma 200
PERIOD_30 = 1_000_000_000 // 30
T0 = 1_000_000_000


@dataclass
class V4l2World:
    """The fake ZED on ``/dev/video0`` of a fake V4L2 bus, its sysfs tree, in virtual time."""

    clock: VirtualClock
    bus: FakeV4l2
    dev: FakeZed
    ctx: DeviceContext
    sys_root: Path
    dev_root: Path
    tmp: Path


@pytest.fixture
def world(tmp_path: Path) -> V4l2World:
    clock = VirtualClock(T0)
    bus, dev, sys_root, dev_root = plug_zed(tmp_path / "root", clock)
    return V4l2World(clock=clock, bus=bus, dev=dev, ctx=DeviceContext(clock=clock),
                     sys_root=sys_root, dev_root=dev_root, tmp=tmp_path)


def make(world: V4l2World, ctx: DeviceContext | None = None, **params: object) -> V4l2Camera:
    params.setdefault("device", "/dev/video0")
    cfg = parse_mapping(V4l2CameraConfig, params)
    return V4l2Camera(cfg, ctx or world.ctx, capture_factory=world.bus.capture,
                      sysfs_root=world.sys_root, dev_root=world.dev_root,
                      buffer_clock=None if ctx is None else world.clock)


def take(cam: Camera, n: int, timeout: float = 2.0) -> list[Frame]:
    out: list[Frame] = []
    seq = -1
    for _ in range(n):
        f = cam.latest(timeout, newer_than=seq)
        assert f is not None, f"no frame within {timeout} s (stats {cam.stats})"
        assert f.seq > seq
        seq = f.seq
        out.append(f)
    return out


def luma(img: np.ndarray) -> int:
    return int(np.median(img))


# --- opening and the mode ---------------------------------------------------------------------


def tree(tmp_path: Path) -> tuple[Path, Path]:
    """A sysfs tree with a webcam, a ZED 2 on USB 3, an old ZED on USB 2 and a vivid node."""
    return make_sysfs(tmp_path / "t", [
        SysfsVideo(0, name="HD Pro Webcam C920", vendor=0x046D, product=0x082D, serial="AB",
                   speed="480", usb_port="1-1"),
        SysfsVideo(1, name="HD Pro Webcam C920", vendor=0x046D, product=0x082D, serial="AB",
                   speed="480", usb_port="1-1", index=1),
        SysfsVideo(2, name="ZED 2", serial="111", usb_port="2-1", by_id=["usb-zed-index0"]),
        SysfsVideo(3, name="ZED 2", serial="111", usb_port="2-1", index=1),
        SysfsVideo(4, name="ZED", product=0xF582, serial="222", speed="480", usb_port="2-2"),
        SysfsVideo(5, name="vivid", vendor=None),
    ])
