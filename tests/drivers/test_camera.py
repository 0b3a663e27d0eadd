"""V4L2 camera over the fake V4L2 backend, replay from real files, discovery and doctor checks.

Time is virtual: the fake device, the capture thread and the test (the consumer) all take part
in one ``VirtualClock``, so a 4 s unplug takes milliseconds and every run is the same.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from tests.fakes.cv2_capture import (
    HD720,
    SAMPLE_CONF,
    VGA,
    FakeV4l2,
    FakeZed,
    SysfsVideo,
    make_sysfs,
)
from youbotloc import registry
from youbotloc.clock import DriftingClock, MonotonicClock, VirtualClock
from youbotloc.config import PluginSpec, loads_config, parse_mapping
from youbotloc.drivers.camera import discovery as v4l2_discovery
from youbotloc.drivers.camera import doctor as camera_doctor
from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
from youbotloc.errors import (
    ConfigError,
    DeviceIOError,
    DeviceStatusError,
    PermissionDeniedError,
    SessionError,
)
from youbotloc.record.replay import ReplayCamera, ReplayCameraConfig, plan_replay, read_frames_index
from youbotloc.registry import DeviceContext

LEFT_BGR = 51    # luma 60 through BT.601 studio range
RIGHT_BGR = 214  # luma 200
PERIOD_30 = 1_000_000_000 // 30
T0 = 1_000_000_000


@pytest.fixture
def world(tmp_path):
    clock = VirtualClock(T0)
    bus = FakeV4l2()
    dev = FakeZed(clock)
    sys_root, dev_root = make_sysfs(tmp_path / "root", [SysfsVideo(0, by_id=[
        "usb-Stereolabs_ZED_2_12345-video-index0"])])
    bus.plug("/dev/video0", dev, str(dev_root / "video0"))
    return SimpleNamespace(clock=clock, bus=bus, dev=dev, ctx=DeviceContext(clock=clock),
                           sys_root=sys_root, dev_root=dev_root, tmp=tmp_path)


def make(world, ctx=None, **params) -> V4l2Camera:
    params.setdefault("device", "/dev/video0")
    cfg = parse_mapping(V4l2CameraConfig, params)
    return V4l2Camera(cfg, ctx or world.ctx, capture_factory=world.bus.capture,
                      sysfs_root=world.sys_root, dev_root=world.dev_root,
                      buffer_clock=None if ctx is None else world.clock)


def take(cam, n: int, timeout: float = 2.0) -> list:
    out, seq = [], -1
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

def test_frames_are_the_left_eye_stamped_with_the_buffer_time(world):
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


def test_right_eye_and_both_eyes(world):
    with world.clock.participant():
        with make(world, eye="right") as cam:
            (f,) = take(cam, 1)
        assert luma(f.image) == RIGHT_BGR and f.right is None
        with make(world, both_eyes=True) as cam:
            (f,) = take(cam, 1)
    assert luma(f.image) == LEFT_BGR and luma(f.right) == RIGHT_BGR


def test_mono_layout_keeps_the_whole_frame(world):
    with world.clock.participant():
        with make(world, mode="1344x376", layout="mono") as cam:
            (f,) = take(cam, 1)
    assert f.image.shape == (376, 1344, 3)


def test_mjpg_camera(world):
    world.dev.formats = ("MJPG", "YUYV")
    with world.clock.participant():
        with make(world, pixel_format="MJPG") as cam:
            (f,) = take(cam, 1)
    assert abs(luma(f.image) - LEFT_BGR) <= 2
    assert world.bus.captures[0].convert_rgb == 1


def test_usb2_zed_refuses_hd720_with_a_clear_message(world):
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


def test_fps_and_pixel_format_are_read_back(world):
    world.dev.modes = {VGA: (15, 30)}
    with pytest.raises(DeviceStatusError, match="30 fps instead of 60"):
        make(world, fps=60).open()
    with pytest.raises(DeviceStatusError, match="pixel format YUYV instead of MJPG"):
        make(world, pixel_format="MJPG").open()


def test_size_changes_only_after_width_and_height(world):
    cap = world.bus.capture("/dev/video0")
    assert cap.set(cv2.CAP_PROP_FRAME_WIDTH, HD720[0])
    assert cap.get(cv2.CAP_PROP_FRAME_WIDTH) == VGA[0]  # not yet
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, HD720[1])
    assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == HD720
    assert cap.get(cv2.CAP_PROP_POS_MSEC) == 0.0  # nothing dequeued yet
    assert not cap.set(cv2.CAP_PROP_BUFFERSIZE, 11)


def test_hd720_on_usb3(world):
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
])
def test_config_errors(params, match):
    with pytest.raises(ConfigError, match=match):
        parse_mapping(V4l2CameraConfig, params)


def test_config_error_names_file_line_and_key():
    cfg = loads_config("camera:\n  plugin: v4l2\n  params:\n    mode: HD2K\n    fps: 30\n",
                       "robot.yaml")
    with pytest.raises(ConfigError, match=r"robot.yaml:3: camera.params: mode HD2K runs at 15"):
        registry.create("camera", cfg.camera, DeviceContext(cfg, VirtualClock()))


def test_registry_creates_it_with_cv2_videocapture(world, monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", world.bus.capture)
    cam = registry.create("camera", PluginSpec("v4l2", {"device": 0}), world.ctx)
    assert isinstance(cam, V4l2Camera)
    assert V4l2Camera.check_available() is None
    with world.clock.participant():
        with cam:
            (f,) = take(cam, 1)
    assert luma(f.image) == LEFT_BGR


def test_open_errors(world, tmp_path):
    world.bus.busy.add("/dev/video0")
    with pytest.raises(DeviceIOError, match="cannot open with the V4L2 backend"):
        make(world).open()
    shutil.rmtree(world.tmp / "root")
    world.sys_root, world.dev_root = make_sysfs(world.tmp / "root", [
        SysfsVideo(0, name="Webcam", vendor=0x046D, product=0x082D)])
    with pytest.raises(DeviceIOError, match="no ZED camera found"):
        make(world, device=None).open()


def test_permission_denied_names_the_video_group(world, tmp_path, monkeypatch):
    node = tmp_path / "video9"
    node.write_text("")
    node.chmod(0)
    if os.geteuid() == 0:  # root may open anything: make the node unreadable to "us"
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m, **k: False if str(p) == str(node)
                            else real(p, m, **k))
    with pytest.raises(PermissionDeniedError, match="video' group"):
        make(world, device=str(node)).open()


# --- the capture thread -----------------------------------------------------------------------

def test_jittered_frames_keep_their_times_and_nothing_is_counted_lost(world):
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


def test_slow_consumer_gets_the_newest_frame_never_a_stale_one(world):
    with world.clock.participant():
        with make(world) as cam:
            seq, ages = -1, []
            for _ in range(10):
                f = cam.latest(1.0, newer_than=seq)
                seq = f.seq
                ages.append(f.meta["age_ns"])
                world.clock.sleep(0.1)  # a slow model: 3 frame periods
            stats = cam.stats
    assert max(ages) < PERIOD_30 + 5_000_000  # never a frame from the V4L2 queue backlog
    assert stats.skipped >= 15  # frames replaced before anybody took them
    assert world.dev.device_dropped == 0  # the thread kept the V4L2 buffers free
    assert stats.last_age_ns == ages[-1]


def test_latest_does_not_block_and_times_out_on_the_clock(world):
    world.dev.modes = {VGA: (15,)}
    with world.clock.participant():
        with make(world, fps=15) as cam:
            (f,) = take(cam, 1)
            start = world.clock.now_ns()
            assert cam.latest(0.0, newer_than=f.seq) is None
            assert world.clock.now_ns() == start
            again = cam.latest(0.0)  # newer_than=-1: the current frame at once
            assert again is not None and again.seq >= f.seq
            assert cam.latest(0.01, newer_than=10**9) is None
            waited = world.clock.now_ns() - start
    assert 10_000_000 <= waited < 20_000_000


def test_lost_frames_are_counted_from_the_buffer_times(world):
    world.dev.lose = {3, 4}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 6)
            stats = cam.stats
    assert stats.dropped == 2
    assert [f.dropped_before for f in frames] == [0, 0, 0, 2, 0, 0]


def test_duplicate_buffers_are_counted_not_delivered(world):
    world.dev.repeat = {2}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 5)
            stats = cam.stats
    assert stats.duplicate == 1
    assert len({f.t_ns for f in frames}) == 5


def test_partial_frame_is_dropped_and_counted(world):
    world.dev.short = {2}
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 4)
            stats = cam.stats
    assert stats.decode_errors == 1 and stats.dropped == 1
    assert frames[2].dropped_before == 1


def test_without_buffer_timestamps_frames_are_stamped_at_dequeue(world):
    world.dev.timestamps = False
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 3)
            stats = cam.stats
    assert all(f.stamp_source == "dequeue" for f in frames)
    assert all(f.t_ns == f.meta["t_dequeue_ns"] and f.meta["buffer_t_ns"] is None
               for f in frames)
    assert stats.stamps_dequeue >= 3 and stats.stamps_v4l2 == 0


def test_forced_buffer_timestamps_fail_without_them(world):
    world.dev.timestamps = False
    with world.clock.participant():
        with make(world, timestamps="v4l2_buffer") as cam:
            with pytest.raises(DeviceStatusError, match="no V4L2 buffer timestamps"):
                cam.latest(1.0)


def test_implausible_buffer_times_fall_back_to_dequeue(world):
    world.dev.stamp_offset_ns = 100 * 10**9  # as if on another clock
    with world.clock.participant():
        with make(world) as cam:
            frames = take(cam, 3)
            stats = cam.stats
            events = cam.pop_events()
    assert all(f.stamp_source == "dequeue" for f in frames)
    assert stats.stamp_fallbacks >= 3
    assert [e.kind for e in events] == ["stamp_fallback"]


def test_buffer_times_are_mapped_onto_another_host_clock(world):
    host = DriftingClock(world.clock, offset_ns=5 * 10**9, name="jetson")
    ctx = DeviceContext(clock=host)
    with world.clock.participant():
        with make(world, ctx=ctx) as cam:
            frames = take(cam, 2)
    handed = {h.t_ns for h in world.dev.handed}
    for f in frames:
        assert f.clock == "jetson" and f.stamp_source == "v4l2_buffer"
        assert f.t_ns - 5 * 10**9 in handed


def test_transient_read_failures_do_not_reconnect(world):
    with world.clock.participant():
        with make(world) as cam:
            take(cam, 2)
            world.dev.fail_reads = 2
            take(cam, 2)
            stats = cam.stats
    assert stats.read_errors == 2 and stats.reconnects == 0


def test_unplug_and_replug_reconnects_with_backoff_and_shows_the_gap(world):
    with world.clock.participant():
        with make(world) as cam:
            before = take(cam, 3)
            world.bus.unplug(world.dev)
            assert cam.latest(0.3, newer_than=before[-1].seq) is None
            assert not cam.stats.connected
            world.clock.sleep(2.9)  # unplugged for 3.2 s in all
            world.bus.plug("/dev/video0", world.dev)
            after = cam.latest(5.0, newer_than=before[-1].seq)
            stats = cam.stats
            events = cam.pop_events()
    assert after is not None and after.seq == before[-1].seq + 1
    gap = after.meta["gap_before_ns"]
    # loss noticed one period after the last frame; attempts 0.5, 1.5 (fail), 3.5 s (works)
    assert 3.5e9 < gap < 3.7e9
    assert after.t_ns - before[-1].t_ns == gap
    assert stats.reconnects == 1 and stats.gaps == 1 and stats.gap_ns_total == gap
    assert stats.connected and stats.read_errors == 3
    assert len(world.bus.captures) == 4  # first open + 3 attempts
    assert [e.kind for e in events] == ["disconnected", "reconnect_failed", "reconnected"]
    assert "reads failed" in events[0].detail
    assert events[2].gap_ns > 3.4e9


def test_reconnect_finds_the_zed_on_a_new_node(world):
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


def test_without_reconnect_the_loss_reaches_the_consumer(world):
    with world.clock.participant():
        with make(world, reconnect=False) as cam:
            (f,) = take(cam, 1)
            world.bus.unplug(world.dev)
            with pytest.raises(DeviceIOError, match="reads failed in a row"):
                cam.latest(1.0, newer_than=f.seq)


def test_close_is_idempotent_and_stops_the_thread(world):
    cam = make(world)
    with world.clock.participant():
        cam.open()
        take(cam, 1)
        cam.close()
        cam.close()
    assert cam._thread is None
    assert all(c.released for c in world.bus.captures)


# --- discovery, calibration, doctor -----------------------------------------------------------

def _tree(tmp_path):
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


def test_scan_reads_usb_ids_serial_speed_and_links(tmp_path):
    sys_root, dev_root = _tree(tmp_path)
    devs = v4l2_discovery.scan(sys_root, dev_root)
    assert [d.number for d in devs] == [0, 1, 2, 3, 4, 5]
    zed2 = devs[2]
    assert (zed2.vendor_id, zed2.product_id, zed2.model, zed2.serial) == (0x2B03, 0xF780,
                                                                          "ZED 2", "111")
    assert zed2.usb3 and zed2.is_capture_node and not devs[3].is_capture_node
    assert zed2.by_id == (str(dev_root / "v4l/by-id/usb-zed-index0"),)
    assert "2b03:f780" in zed2.describe() and "USB 3" in zed2.describe()
    assert devs[0].model is None and devs[0].usb3 is False
    assert devs[5].vendor_id is None and "no USB ids" in devs[5].describe()
    assert [d.number for d in v4l2_discovery.find_zeds(sys_root, dev_root)] == [2, 4]
    assert v4l2_discovery.find_zed(sys_root, dev_root, serial="222").model == "ZED"
    assert v4l2_discovery.find_zed(sys_root, dev_root, serial="999") is None
    link = dev_root / "v4l/by-id/usb-zed-index0"
    assert v4l2_discovery.info_for_node(str(link), sys_root, dev_root).number == 2
    assert v4l2_discovery.scan(tmp_path / "nothing", dev_root) == []


def test_serial_picks_the_zed_and_its_calibration_for_rectification(world):
    shutil.rmtree(world.tmp / "root")
    world.sys_root, world.dev_root = _tree(world.tmp)
    world.bus.plug(str(world.dev_root / "video4"), world.dev)
    calib = world.tmp / "calib"
    calib.mkdir()
    (calib / "SN222.conf").write_text(SAMPLE_CONF)
    with world.clock.participant():
        with make(world, device=None, serial="222", calibration=str(calib),
                  rectify=True) as cam:
            (f,) = take(cam, 1)
            desc = cam.describe()
            maps = cam.rectify_maps
    assert desc["node"] == str(world.dev_root / "video4") and desc["serial"] == "222"
    assert desc["calibration"].endswith("SN222.conf") and desc["rectify"]
    assert maps is not None and maps.size == (672, 376)
    assert f.image.shape == (376, 672, 3) and luma(f.image) == LEFT_BGR


def test_bad_calibration_fails_open_before_the_camera_is_opened(world):
    (world.tmp / "SN12345.conf").write_text("[STEREO]\nBaseline=120\n")
    with pytest.raises(ConfigError, match="not a ZED calibration file"):
        make(world, device=None, calibration=str(world.tmp)).open()
    assert world.bus.captures == []


def _checks(cfg_text, sys_root, dev_root):
    cfg = loads_config(cfg_text, "robot.yaml")
    return {c.name: c for c in camera_doctor.doctor_checks(cfg, sysfs_root=sys_root,
                                                           dev_root=dev_root)}


def test_doctor_lists_cameras_and_checks_the_v4l2_setup(tmp_path):
    sys_root, dev_root = _tree(tmp_path)
    (tmp_path / "SN111.conf").write_text(SAMPLE_CONF)
    checks = _checks(f"camera:\n  plugin: v4l2\n  params:\n    calibration: {tmp_path}\n",
                     sys_root, dev_root)
    assert checks["cameras found"].status == "ok"
    assert "ZED 2" in checks["cameras found"].detail and "C920" in checks["cameras found"].detail
    assert checks["camera device"].status == "ok" and "video2" in checks["camera device"].detail
    assert checks["camera permissions"].status == "ok"
    assert checks["camera USB speed"].status == "ok"
    assert checks["camera calibration"].status == "ok"
    assert "baseline 119.9 mm" in checks["camera calibration"].detail


def test_doctor_fails_hd720_on_usb2_and_a_missing_calibration(tmp_path):
    sys_root, dev_root = _tree(tmp_path)
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    serial: 222\n    mode: HD720\n"
                     f"    calibration: {tmp_path}\n", sys_root, dev_root)
    assert checks["camera USB speed"].status == "fail"
    assert "USB 3" in checks["camera USB speed"].fix
    assert checks["camera calibration"].status == "fail"
    assert "SN222.conf" in checks["camera calibration"].detail


def test_doctor_without_cameras_and_with_bad_params(tmp_path):
    empty = tmp_path / "empty"
    checks = _checks("camera:\n  plugin: v4l2\n", empty, empty)
    assert checks["cameras found"].status == "warn"
    assert checks["camera device"].status == "fail"
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    device: /nonexistent/video7\n",
                     empty, empty)
    assert checks["camera device"].status == "fail"
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    fps: -1\n", empty, empty)
    assert checks["camera v4l2 params"].status == "fail"
    assert "robot.yaml:4" in checks["camera v4l2 params"].detail
    checks = _checks("camera:\n  plugin: sim\n", empty, empty)
    assert checks["cameras found"].status == "skip" and len(checks) == 1


# --- replay -----------------------------------------------------------------------------------

def _image(value: int, size=(48, 64)) -> np.ndarray:
    return np.full((*size, 3), value, np.uint8)


def _folder(path: Path, n: int, names=None) -> list[Path]:
    path.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(n):
        f = path / (names[i] if names else f"{i:06d}.png")
        cv2.imwrite(str(f), _image(10 * i))
        files.append(f)
    return files


def _session(root: Path, times: list[int], extra: str = "") -> Path:
    _folder(root / "frames", len(times))
    lines = ["file,t_ns" + (",seq" if extra else "")]
    for i, t in enumerate(times):
        lines.append(f"frames/{i:06d}.png,{t}" + (f",{i}" if extra else ""))
    (root / "frames.csv").write_text("\n".join(lines) + "\n")
    return root


def replay(ctx, **params) -> ReplayCamera:
    return ReplayCamera(parse_mapping(ReplayCameraConfig, params), ctx)


def drain(cam, timeout=5.0) -> list:
    out, seq = [], -1
    while True:
        f = cam.latest(timeout, newer_than=seq)
        if f is None:
            return out
        seq = f.seq
        out.append(f)


def test_image_folder_replays_in_name_order_at_the_given_fps(tmp_path):
    _folder(tmp_path / "imgs", 3, names=["img10.png", "img2.png", "img1.png"])
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"), fps=10) as cam:
            frames = drain(cam)
            assert cam.finished
            assert cam.latest(1.0, newer_than=frames[-1].seq) is None
            events = cam.pop_events()
    assert [Path(f.meta["file"]).name for f in frames] == ["img1.png", "img2.png", "img10.png"]
    assert [int(f.image[0, 0, 0]) for f in frames] == [20, 10, 0]
    assert [f.t_ns - frames[0].t_ns for f in frames] == [0, 100_000_000, 200_000_000]
    assert all(f.stamp_source == "file" and f.clock == "host_mono" for f in frames)
    assert [f.meta["source_t_ns"] for f in frames] == [0, 100_000_000, 200_000_000]
    assert [e.kind for e in events] == ["end"]


@pytest.mark.parametrize("which", ["session", "frames", "csv"])
def test_session_frames_use_the_recorded_capture_times(tmp_path, which):
    times = [5_000_000_000, 5_070_000_000, 5_100_000_000, 5_200_000_000]
    root = _session(tmp_path / "s1", times, extra="seq")
    path = {"session": root, "frames": root / "frames", "csv": root / "frames.csv"}[which]
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(path)) as cam:
            frames = drain(cam)
    assert [f.meta["source_t_ns"] for f in frames] == times
    assert [f.t_ns - frames[0].t_ns for f in frames] == [t - times[0] for t in times]
    assert frames[0].meta["source_clock"] == "host_mono"


def test_source_timestamps_and_speed(tmp_path):
    times = [5_000_000_000, 5_100_000_000, 5_300_000_000]
    root = _session(tmp_path / "s", times)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(root), timestamps="source",
                    speed=2.0) as cam:
            start = clock.now_ns()
            frames = drain(cam)
            elapsed = clock.now_ns() - start
    assert [f.t_ns for f in frames] == times and frames[0].clock == "host_mono"
    assert 150_000_000 <= elapsed < 200_000_000  # 300 ms of recording at speed 2


def test_missing_listed_image_is_skipped_and_counted(tmp_path):
    root = _session(tmp_path / "s", [1_000, 2_000, 3_000])
    (root / "frames" / "000001.png").unlink()
    with replay(DeviceContext(clock=MonotonicClock()), path=str(root), realtime=False) as cam:
        frames = drain(cam, timeout=2.0)
        stats = cam.stats
    assert [f.meta["index"] for f in frames] == [0, 2]
    assert frames[1].dropped_before == 1 and stats.dropped == 1


def test_as_fast_as_possible_delivers_every_frame_to_a_slow_consumer(tmp_path):
    _folder(tmp_path / "imgs", 6)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"),
                    realtime=False) as cam:
            frames, seq = [], -1
            while (f := cam.latest(1.0, newer_than=seq)) is not None:
                frames.append(f)
                seq = f.seq
                clock.sleep(0.5)  # much slower than 15 fps
            stats = cam.stats
    assert [f.meta["index"] for f in frames] == list(range(6))
    assert stats.skipped == 0 and stats.new == 6


def test_loop_keeps_counting_and_time_moving(tmp_path):
    _folder(tmp_path / "imgs", 3)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"), fps=10,
                    loop=True) as cam:
            frames = take(cam, 7)
    assert [f.meta["loop"] for f in frames] == [0, 0, 0, 1, 1, 1, 2]
    assert [f.meta["index"] for f in frames] == [0, 1, 2, 0, 1, 2, 0]
    steps = np.diff([f.t_ns for f in frames])
    assert (steps == 100_000_000).all()


def test_video_file_with_side_by_side_frames(tmp_path):
    path = tmp_path / "zed.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20, VGA)
    for i in range(5):
        img = np.zeros((VGA[1], VGA[0], 3), np.uint8)
        img[:, : VGA[0] // 2] = 40 + 20 * i
        img[:, VGA[0] // 2:] = 250
        writer.write(img)
    writer.release()
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(path), both_eyes=True) as cam:
            frames = drain(cam)
            n = len(cam)
            desc = cam.describe()
    assert n == 5 and desc["source"] == "video" and desc["fps"] == 20
    assert [f.meta["index"] for f in frames] == list(range(5))
    assert all(f.image.shape == (376, 672, 3) for f in frames)
    assert [abs(luma(f.image) - (40 + 20 * i)) <= 3 for i, f in enumerate(frames)] == [True] * 5
    assert luma(frames[0].right) >= 245
    assert [f.meta["source_t_ns"] for f in frames] == [i * 50_000_000 for i in range(5)]


def test_replay_registry_and_path_errors(tmp_path):
    ctx = DeviceContext(clock=MonotonicClock())
    cam = registry.create("camera", PluginSpec("replay", {"path": str(tmp_path)}), ctx)
    with pytest.raises(ConfigError, match="holds no images"):
        cam.open()
    with pytest.raises(ConfigError, match="does not exist"):
        replay(ctx, path=str(tmp_path / "nope")).open()
    bogus = tmp_path / "notes.txt"
    bogus.write_text("hello")
    with pytest.raises(ConfigError, match="not a video OpenCV can read"):
        replay(ctx, path=str(bogus)).open()
    with pytest.raises(ConfigError, match="missing required key 'path'"):
        parse_mapping(ReplayCameraConfig, {})


@pytest.mark.parametrize("text,match", [
    ("name,time\na.png,1\n", r"frames.csv:1: expected columns file,t_ns"),
    ("file,t_ns\na.png,1\nb.png,1.5e9\nc.png,3\n", r"frames.csv:3: t_ns '1.5e9' is not an "
     "integer"),
    ("file,t_ns\n", "no frames listed"),
])
def test_bad_frames_index(tmp_path, text, match):
    (tmp_path / "frames.csv").write_text(text)
    with pytest.raises(SessionError, match=match):
        plan_replay(tmp_path)


def test_torn_last_line_of_a_killed_recording_is_dropped(tmp_path):
    (tmp_path / "frames.csv").write_text("file,t_ns\nframes/0.jpg,10\nframes/1.jpg,20\nframes/2.j")
    assert [t for _, t, _ in read_frames_index(tmp_path / "frames.csv")] == [10, 20]


def test_frames_index_reader_keeps_extra_columns(tmp_path):
    (tmp_path / "frames.csv").write_text("file,t_ns,clock,seq\nframes/0.jpg,12,host_mono,0\n")
    ((path, t, extra),) = read_frames_index(tmp_path / "frames.csv")
    assert path == tmp_path / "frames/0.jpg" and t == 12
    assert extra == {"clock": "host_mono", "seq": "0"}
    assert plan_replay(tmp_path).source_clock == "host_mono"


def test_doctor_checks_a_replay_source(tmp_path):
    root = _session(tmp_path / "s", [1, 2, 3])
    checks = _checks(f"camera:\n  plugin: replay\n  params:\n    path: {root}\n",
                     tmp_path / "x", tmp_path / "x")
    assert checks["replay source"].status == "ok" and "3 frames" in checks["replay source"].detail
    (root / "frames" / "000002.png").unlink()
    checks = _checks(f"camera:\n  plugin: replay\n  params:\n    path: {root}\n",
                     tmp_path / "x", tmp_path / "x")
    assert checks["replay source"].status == "warn"


# --- real hardware (opt-in) -------------------------------------------------------------------

@pytest.mark.hardware
@pytest.mark.skipif(os.environ.get("YOUBOTLOC_HARDWARE") != "1",
                    reason="needs a camera: YOUBOTLOC_HARDWARE=1 [YOUBOTLOC_CAMERA=/dev/videoN]")
def test_real_camera():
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


# --- replay traps (issue 13) ------------------------------------------------------------------

def test_pattern_picks_the_colour_frames_of_a_mixed_folder(tmp_path, caplog):
    folder = tmp_path / "seq"
    _folder(folder, 3, names=["0.jpg", "1.jpg", "2.jpg"])
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64), 1000 * i, np.uint16))
    with caplog.at_level("WARNING"):
        assert len(plan_replay(folder).items) == 6  # every image file, with a warning
    assert "mixes .jpg and .png" in caplog.text and "pattern" in caplog.text
    plan = plan_replay(folder, pattern="*.jpg")
    assert [i.file.name for i in plan.items] == ["0.jpg", "1.jpg", "2.jpg"]
    with pytest.raises(ConfigError, match="matches no image"):
        plan_replay(folder, pattern="*.bmp")
    with pytest.raises(ConfigError, match="relative"):
        plan_replay(folder, pattern="../*.jpg")
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(folder), pattern="*.jpg") as cam:
            assert len(drain(cam)) == 3


@pytest.mark.parametrize("realtime", [False, True])
def test_replay_stamps_keep_the_source_spacing_from_the_first_request(tmp_path, realtime):
    times = [5_000_000_000, 5_033_000_000, 5_066_000_000, 5_166_000_000, 5_199_000_000]
    root = _session(tmp_path / "s", times)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(root), realtime=realtime) as cam:
            clock.sleep(2.5)  # the consumer starts late (devices still opening)
            asked = clock.now_ns()
            frames = drain(cam)
    t = [f.t_ns for f in frames]
    assert t[0] >= asked and t[0] - asked < 10_000_000
    assert np.diff(t).tolist() == np.diff(times).tolist()


def test_replayed_files_carry_their_bytes_unless_split(tmp_path):
    _folder(tmp_path / "imgs", 2, names=["a.jpg", "b.png"])
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs")) as cam:
            frames = drain(cam)
    assert [f.meta["source_format"] for f in frames] == ["jpeg", "png"]
    assert [f.meta["source_bytes"] for f in frames] == [
        (tmp_path / "imgs" / n).read_bytes() for n in ("a.jpg", "b.png")]
    cv2.imwrite(str(tmp_path / "sbs.jpg"), np.zeros((VGA[1], VGA[0], 3), np.uint8))
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "sbs.jpg")) as cam:
            f = drain(cam)[0]
    assert f.image.shape == (376, 672, 3) and "source_bytes" not in f.meta
