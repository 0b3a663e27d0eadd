"""The V4L2 camera over the fake V4L2 backend: the mode, the eyes, buffer timestamps, counters.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.drivers.camera.v4l2world import (
    LEFT_BGR,
    PERIOD_30,
    RIGHT_BGR,
    V4l2World,
    luma,
    make,
    take,
)
from tests.fakes.cv2_capture import (
    HD720,
    SAMPLE_CONF,
    VGA,
    SysfsVideo,
    make_sysfs,
)
from youbotloc import registry
from youbotloc.clock import DriftingClock, VirtualClock
from youbotloc.config import PluginSpec, loads_config, parse_mapping
from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
from youbotloc.errors import (
    ConfigError,
    DeviceIOError,
    DeviceStatusError,
    PermissionDeniedError,
)
from youbotloc.registry import DeviceContext


def test_frames_are_the_left_eye_stamped_with_the_buffer_time(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 8)
            stats = cam.stats
            desc = cam.describe()
    handed = {h.t_ns for h in world.dev.handed}
    for f in frames:
        assert f.image.shape == (376, 672, 3) and f.image.dtype == np.uint8
        assert luma(f.image) == LEFT_BGR
        assert f.right is None
        assert f.stamp_source == "v4l2_buffer" and f.clock == "host_mono"
        assert f.t_ns in handed  # exactly the buffer time (start of exposure)
        assert f.meta["t_dequeue_ns"] >= f.t_ns
        assert f.meta["age_ns"] >= 0
    assert [f.seq for f in frames] == list(range(8))
    assert stats.new >= 8 and stats.dropped == 0 and stats.duplicate == 0
    assert stats.stamps_v4l2 >= 8 and stats.connected
    assert desc["negotiated"] == {"width": 1344, "height": 376, "fps": 30.0, "fourcc": "YUYV",
                                  "buffer_count": 2, "backend": "V4L2"}
    assert desc["serial"] == "12345" and desc["model"] == "ZED 2"
    assert desc["by_id"] == [str(world.dev_root / "v4l/by-id/usb-Stereolabs_ZED_2_12345-"
                                                  "video-index0")]
    cap = world.bus.captures[0]
    assert cap.api == cv2.CAP_V4L2 and cap.convert_rgb == 0 and cap.buffers == 2
    assert cap.released  # closed


def test_right_eye_and_both_eyes(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, eye="right") as cam:
            (f,) = take(cam, 1)
        assert luma(f.image) == RIGHT_BGR and f.right is None
        with make(world, both_eyes=True) as cam:
            (f,) = take(cam, 1)
    assert f.right is not None
    assert luma(f.image) == LEFT_BGR and luma(f.right) == RIGHT_BGR


def test_right_every_converts_the_right_eye_of_every_nth_frame(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, both_eyes=True, right_every=3) as cam:
            frames = take(cam, 7)
            desc = cam.describe()
    assert [f.seq for f in frames] == list(range(7))
    assert [f.right is not None for f in frames] == [True, False, False, True, False, False,
                                                      True]
    assert all(luma(f.image) == LEFT_BGR for f in frames)
    assert all(luma(f.right) == RIGHT_BGR for f in frames if f.right is not None)
    assert desc["right_every"] == 3


def test_rectified_eyes_report_their_intrinsics_and_the_baseline(world: V4l2World) -> None:
    conf = world.tmp / "SN12345.conf"
    conf.write_text(SAMPLE_CONF)
    with world.clock.participant():
        with make(world, mode="HD720", fps=60, both_eyes=True, rectify=True,
                  calibration=str(conf)) as cam:
            (f,) = take(cam, 1)
            desc = cam.describe()
    assert f.image.shape == f.right.shape == (720, 1280, 3)  # type: ignore[union-attr]
    # the rectified projection of the left eye, from SAMPLE_CONF's [*_CAM_HD] and [STEREO]
    k1 = np.array([[533.2, 0, 652.95], [0, 533.05, 363.25], [0, 0, 1]])
    k2 = np.array([[533.55, 0, 651.6], [0, 533.4, 366.85], [0, 0, 1]])
    d1 = np.array([-0.0563, 0.0301, 0.0002, -0.0001, -0.0115])
    d2 = np.array([-0.0551, 0.0288, 0.0001, 0.0003, -0.0109])
    r, _ = cv2.Rodrigues(np.array([0.0022, 0.0061, -0.0012]))
    t = np.array([[-0.119907], [0.0421e-3], [-0.3211e-3]])
    p1 = cv2.stereoRectify(k1, d1, k2, d2, (1280, 720), r, t, flags=cv2.CALIB_ZERO_DISPARITY,
                           alpha=0, newImageSize=(1280, 720))[2]
    assert desc["intrinsics"] == pytest.approx({"fx": p1[0, 0], "fy": p1[1, 1], "cx": p1[0, 2],
                                                "cy": p1[1, 2], "width": 1280, "height": 720})
    assert desc["baseline_m"] == pytest.approx(0.119907)
    from youbotloc.record.meta import camera_geometry  # what session.json gets from it
    geo = camera_geometry(desc)
    assert geo["stereo"] == {"baseline_m": pytest.approx(0.119907)}
    assert geo["intrinsics"]["fx"] == pytest.approx(p1[0, 0])


def test_unrectified_eyes_report_no_pinhole_intrinsics(world: V4l2World) -> None:
    conf = world.tmp / "SN12345.conf"
    conf.write_text(SAMPLE_CONF)
    with world.clock.participant():
        with make(world, both_eyes=True, calibration=str(conf)) as cam:
            take(cam, 1)
            desc = cam.describe()
    assert "intrinsics" not in desc and "baseline_m" not in desc


def test_mono_layout_keeps_the_whole_frame(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, mode="1344x376", layout="mono") as cam:
            (f,) = take(cam, 1)
    assert f.image.shape == (376, 1344, 3)


def test_mjpg_camera(world: V4l2World) -> None:
    world.dev.formats = ("MJPG", "YUYV")
    with world.clock.participant():
        with make(world, pixel_format="MJPG") as cam:
            (f,) = take(cam, 1)
    assert abs(luma(f.image) - LEFT_BGR) <= 2
    assert world.bus.captures[0].convert_rgb == 1


def test_usb2_zed_refuses_hd720_with_a_clear_message(world: V4l2World) -> None:
    world.dev.modes = {VGA: (15, 30, 60, 100)}
    shutil.rmtree(world.tmp / "root")
    world.sys_root, world.dev_root = make_sysfs(world.tmp / "root", [SysfsVideo(0, speed="480")])
    cam = make(world, mode="HD720", fps=30)
    with pytest.raises(DeviceStatusError) as err:
        cam.open()
    msg = str(err.value)
    assert "did not take HD720 2560x720 at 30 fps YUYV" in msg
    assert "size 1344x376 instead of 2560x720" in msg
    assert "on USB 2" in msg and "set mode: VGA" in msg
    assert world.bus.captures[-1].released  # nothing left open


def test_fps_and_pixel_format_are_read_back(world: V4l2World) -> None:
    world.dev.modes = {VGA: (15, 30)}
    with pytest.raises(DeviceStatusError, match="30 fps instead of 60"):
        make(world, fps=60).open()
    with pytest.raises(DeviceStatusError, match="pixel format YUYV instead of MJPG"):
        make(world, pixel_format="MJPG").open()


def test_size_changes_only_after_width_and_height(world: V4l2World) -> None:
    cap = world.bus.capture("/dev/video0")
    assert cap.set(cv2.CAP_PROP_FRAME_WIDTH, HD720[0])
    assert cap.get(cv2.CAP_PROP_FRAME_WIDTH) == VGA[0]  # not yet
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, HD720[1])
    assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == HD720
    assert cap.get(cv2.CAP_PROP_POS_MSEC) == 0.0  # nothing dequeued yet
    assert not cap.set(cv2.CAP_PROP_BUFFERSIZE, 11)


def test_hd720_on_usb3(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, mode="HD720", fps=60) as cam:
            (f,) = take(cam, 1)
    assert f.image.shape == (720, 1280, 3)


@pytest.mark.parametrize("params,match", [
    ({"mode": "HD2K", "fps": 30}, "HD2K runs at 15 fps, not 30"),
    ({"mode": "4K"}, "unknown ZED mode '4K'"),
    ({"rectify": True}, "rectify needs a calibration"),
    ({"pixel_format": "RGB3"}, "expected one of 'YUYV', 'MJPG'"),
    ({"buffer_count": 0}, "must be >= 1"),
    ({"mode": "1343x376"}, "multiple of 4"),
    ({"exposure": 3}, "unknown key"),
    ({"right_every": 2}, "right_every needs both_eyes"),
    ({"both_eyes": True, "right_every": 0}, "must be >= 1"),
])
def test_config_errors(params, match) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_mapping(V4l2CameraConfig, params)


def test_config_error_names_file_line_and_key() -> None:
    cfg = loads_config("camera:\n  plugin: v4l2\n  params:\n    mode: HD2K\n    fps: 30\n",
                       "robot.yaml")
    with pytest.raises(ConfigError, match=r"robot.yaml:3: camera.params: mode HD2K runs at 15"):
        registry.create("camera", cfg.camera, DeviceContext(cfg, VirtualClock()))


def test_registry_creates_it_with_cv2_videocapture(world: V4l2World,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cv2, "VideoCapture", world.bus.capture)
    cam = registry.create("camera", PluginSpec("v4l2", {"device": 0}), world.ctx)
    assert isinstance(cam, V4l2Camera)
    assert V4l2Camera.check_available() is None
    with world.clock.participant():
        with cam:
            (f,) = take(cam, 1)
    assert luma(f.image) == LEFT_BGR


def test_open_errors(world: V4l2World, tmp_path: Path) -> None:
    world.bus.busy.add("/dev/video0")
    with pytest.raises(DeviceIOError, match="cannot open with the V4L2 backend"):
        make(world).open()
    shutil.rmtree(world.tmp / "root")
    world.sys_root, world.dev_root = make_sysfs(world.tmp / "root", [
        SysfsVideo(0, name="Webcam", vendor=0x046D, product=0x082D)])
    with pytest.raises(DeviceIOError, match="no ZED camera found"):
        make(world, device=None).open()


def test_permission_denied_names_the_video_group(world: V4l2World, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    node = tmp_path / "video9"
    node.write_text("")
    node.chmod(0)
    if os.geteuid() == 0:  # root may open anything: make the node unreadable to "us"
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p) == str(node)
                            else real(p, m, **k))
    with pytest.raises(PermissionDeniedError, match="video' group"):
        make(world, device=str(node)).open()


def test_jittered_frames_keep_their_times_and_nothing_is_counted_lost(world: V4l2World) -> None:
    world.dev.jitter_ns = PERIOD_30 * 4 // 10
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 30)
            stats = cam.stats
    times = [f.t_ns for f in frames]
    assert times == sorted(times) and len(set(times)) == 30
    handed = {h.t_ns for h in world.dev.handed}
    assert set(times) <= handed
    assert stats.dropped == 0 and all(f.dropped_before == 0 for f in frames)


def test_lost_frames_are_counted_from_the_buffer_times(world: V4l2World) -> None:
    world.dev.lose = {3, 4}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 6)
            stats = cam.stats
    assert stats.dropped == 2
    assert [f.dropped_before for f in frames] == [0, 0, 0, 2, 0, 0]


def test_a_starved_capture_thread_loses_frames_in_the_full_buffers_and_counts_them(
        world: V4l2World) -> None:
    """Load: the capture thread gets no CPU for 200 ms (6 frame periods at 30 fps). The
    device fills its 2 V4L2 buffers and loses the frames after them, as a real one does;
    the driver counts exactly those, from the gap in the buffer times."""
    class Starved:
        def __init__(self, cap: Any) -> None:
            self.cap, self.reads = cap, 0

        def read(self) -> Any:
            self.reads += 1
            if self.reads == 4:
                world.clock.sleep(0.2)
            return self.cap.read()

        def __getattr__(self, name: str) -> Any:
            return getattr(self.cap, name)

    cfg = parse_mapping(V4l2CameraConfig, {"device": "/dev/video0"})
    cam = V4l2Camera(cfg, world.ctx, capture_factory=lambda *a: Starved(world.bus.capture(*a)),
                     sysfs_root=world.sys_root, dev_root=world.dev_root)
    with world.clock.participant():
        with cam:
            frames = take(cam, 8)
            stats = cam.stats
    # the stall begins right after frame 2 was read; frames 3..8 fall due during it, 3 and 4
    # find the two buffers free, 5..8 are lost at the device
    assert [h.k for h in world.dev.handed][:6] == [0, 1, 2, 3, 4, 9]
    assert world.dev.device_dropped == 4
    assert [f.dropped_before for f in frames] == [0, 0, 0, 0, 4, 0, 0, 0]
    assert stats.dropped == 4


def test_duplicate_buffers_are_counted_not_delivered(world: V4l2World) -> None:
    world.dev.repeat = {2}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 5)
            stats = cam.stats
    assert stats.duplicate == 1
    assert len({f.t_ns for f in frames}) == 5


def test_partial_frame_is_dropped_and_counted(world: V4l2World) -> None:
    world.dev.short = {2}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 4)
            stats = cam.stats
    assert stats.decode_errors == 1 and stats.dropped == 1
    assert frames[2].dropped_before == 1


def test_without_buffer_timestamps_frames_are_stamped_at_dequeue(world: V4l2World) -> None:
    world.dev.timestamps = False
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 3)
            stats = cam.stats
    assert all(f.stamp_source == "dequeue" for f in frames)
    assert all(f.t_ns == f.meta["t_dequeue_ns"] and f.meta["buffer_t_ns"] is None
               for f in frames)
    assert stats.stamps_dequeue >= 3 and stats.stamps_v4l2 == 0


def test_forced_buffer_timestamps_fail_without_them(world: V4l2World) -> None:
    world.dev.timestamps = False
    with world.clock.participant():
        with make(world, timestamps="v4l2_buffer") as cam:
            with pytest.raises(DeviceStatusError, match="no V4L2 buffer timestamps"):
                cam.latest(1.0)


def test_implausible_buffer_times_fall_back_to_dequeue(world: V4l2World) -> None:
    world.dev.stamp_offset_ns = 100 * 10**9  # as if on another clock
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 3)
            stats = cam.stats
            events = cam.pop_events()
    assert all(f.stamp_source == "dequeue" for f in frames)
    assert stats.stamp_fallbacks >= 3
    assert [e.kind for e in events] == ["stamp_fallback"]


def test_buffer_times_are_mapped_onto_another_host_clock(world: V4l2World) -> None:
    host = DriftingClock(world.clock, offset_ns=5 * 10**9, name="jetson")
    ctx = DeviceContext(clock=host)
    with world.clock.participant():
        with make(world, ctx=ctx) as cam:
            frames = take(cam, 2)
    handed = {h.t_ns for h in world.dev.handed}
    for f in frames:
        assert f.clock == "jetson" and f.stamp_source == "v4l2_buffer"
        assert f.t_ns - 5 * 10**9 in handed


def test_reconnect_finds_the_zed_on_a_new_node(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, device=None) as cam:
            before = take(cam, 2)
            assert cam.describe()["node"] == str(world.dev_root / "video0")
            world.bus.unplug(world.dev)
            shutil.rmtree(world.tmp / "root")
            make_sysfs(world.tmp / "root", [SysfsVideo(4)])
            world.bus.plug(str(world.dev_root / "video4"), world.dev)
            after = cam.latest(5.0, newer_than=before[-1].seq)
            node = cam.describe()["node"]
    assert after is not None and "gap_before_ns" in after.meta
    assert node == str(world.dev_root / "video4")


def test_bad_calibration_fails_open_before_the_camera_is_opened(world: V4l2World) -> None:
    (world.tmp / "SN12345.conf").write_text("[STEREO]\nBaseline=120\n")
    with pytest.raises(ConfigError, match="not a ZED calibration file"):
        make(world, device=None, calibration=str(world.tmp)).open()
    assert world.bus.captures == []


# --- real hardware (opt-in) -------------------------------------------------------------------

@pytest.mark.hardware
@pytest.mark.skipif(os.environ.get("YOUBOTLOC_HARDWARE") != "1",
                    reason="needs a camera: YOUBOTLOC_HARDWARE=1 [YOUBOTLOC_CAMERA=/dev/videoN]")
def test_real_camera() -> None:
    params = {"device": os.environ.get("YOUBOTLOC_CAMERA") or None,
              "mode": os.environ.get("YOUBOTLOC_CAMERA_MODE", "VGA"), "fps": 30}
    cam = V4l2Camera(parse_mapping(V4l2CameraConfig, params), DeviceContext())
    with cam:
        frames = take(cam, 60, timeout=3.0)
        stats = cam.stats
    times = [f.t_ns for f in frames]
    assert times == sorted(times)
    period = float(np.median(np.diff(times)))
    assert abs(period - 1e9 / 30) < 0.2e9 / 30
    assert all(f.meta["age_ns"] < 100_000_000 for f in frames)
    assert stats.stamps_v4l2 > 0, "the V4L2 backend gave no buffer timestamps"
