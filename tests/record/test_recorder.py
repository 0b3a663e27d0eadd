"""The recorder: crash safety (SIGKILL, SIGTERM), a full disk, device errors, driving."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fakes.fs import FillingFileSystem
from tests.fakes.record_world import FakeBase, FakeWorld, record_fake, recorder_config
from youbotloc.errors import SessionError
from youbotloc.record import session as fmt
from youbotloc.record.session import Session
from youbotloc.record.status import RecordStatus, format_status
from youbotloc.types import BaseSample

REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent("""
    import signal, sys, threading
    sys.path.insert(0, {repo!r})
    from tests.fakes.record_world import record_fake
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    record_fake({out!r}, None, stop=stop)
    print("clean exit", flush=True)
""")


def _start_child(out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", CHILD.format(repo=str(REPO), out=str(out))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_frames(out: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 20) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        f = out / fmt.FRAMES_FILE
        if f.exists() and f.read_bytes().count(b"\n") > n:
            return
        time.sleep(0.05)
    raise AssertionError("the child recorded too few frames in time")


def test_sigkill_mid_write_leaves_a_session_that_builds(tmp_path: Path) -> None:
    from youbotloc.dataset.build import build_dataset
    out = tmp_path / "killed"
    proc = _start_child(out)
    try:
        _wait_frames(out, 150, proc)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    s = Session.open(out)
    assert not s.finished and s.state == "unfinished"
    assert (out / fmt.MARKER_FILE).exists()
    n = s.frames["t_ns"].size
    assert n >= 150
    # every listed frame is complete; at most the in-flight ones are missing
    listed = (out / fmt.FRAMES_FILE).read_bytes().count(b"\n") - 1
    assert listed - n <= 1
    # what was lost is at most the last second: the base log reaches the last frame's time
    assert s.ground_truth is not None
    assert s.ground_truth["t_ns"][-1] >= s.frames["t_ns"][-1] - 1_000_000_000
    summary = build_dataset([out], tmp_path / "ds", label_source="ground_truth")
    assert summary.unfinished == ["killed"]
    assert summary.kept >= n - 2  # the last frame(s) may lie past the last label sample
    # and the next recording notices the unfinished one
    import logging
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    h = Keep()
    logging.getLogger("youbotloc.record.recorder").addHandler(h)
    try:
        record_fake(tmp_path / "next", 0.2)
    finally:
        logging.getLogger("youbotloc.record.recorder").removeHandler(h)
    assert any("unfinished" in r.getMessage() for r in records)


def test_sigterm_finishes_cleanly_within_seconds(tmp_path: Path) -> None:
    out = tmp_path / "termed"
    proc = _start_child(out)
    _wait_frames(out, 30, proc)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=15)
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 0, stderr
    assert "clean exit" in stdout
    s = Session.open(out)
    assert s.finished and s.state == "finished"
    assert s.meta["stop_reason"] == "stopped"
    assert s.meta["counts"]["frames"] == s.frames["t_ns"].size


def test_enospc_stops_cleanly_and_keeps_what_was_written(tmp_path: Path) -> None:
    """The disk fills while the free-space probe still says there is room (stale probe):
    the writers hit ENOSPC through the fake filesystem boundary (tests/fakes/fs.py)."""
    fs = FillingFileSystem(budget=600_000, report_free=10**12)
    out = record_fake(tmp_path / "full", 60.0, fs=fs)
    assert fs.enospc >= 1
    s = Session.open(out)
    assert s.finished and s.state == "disk_full"
    assert s.meta["stop_reason"] == "disk_full"
    n = s.frames["t_ns"].size
    assert 10 < n < 1800
    assert not list((out / "frames").glob("*.tmp*"))
    # everything listed is readable and builds
    from youbotloc.dataset.build import build_dataset
    assert build_dataset([out], tmp_path / "ds").kept >= n - 2


def test_low_free_disk_stops_before_the_disk_is_full(tmp_path: Path) -> None:
    cfg = recorder_config(stop_free_disk_mb=1.0)
    fs = FillingFileSystem(budget=1_600_000)  # the probe reports the real budget left
    out = record_fake(tmp_path / "low", 60.0, fs=fs, cfg=cfg)
    s = Session.open(out)
    assert s.state == "disk_full"
    assert fs.enospc == 0  # stopped by the probe, before any write failed
    assert any(e["kind"] == "disk_full" for e in s.events())


def test_refuses_to_start_on_a_full_disk(tmp_path: Path) -> None:
    cfg = recorder_config(min_free_disk_mb=500.0)
    with pytest.raises(SessionError, match="min_free_disk_mb"):
        record_fake(tmp_path / "s", 1.0, cfg=cfg, fs=FillingFileSystem(budget=10_000_000))
    assert not (tmp_path / "s").exists()


def test_base_read_failures_are_logged_and_retried(tmp_path: Path) -> None:
    w = FakeWorld()
    out = record_fake(tmp_path / "s", 3.0, world=w, base=FakeBase(w, fail_every=50))
    s = Session.open(out)
    assert s.finished
    errors = [e for e in s.events() if e["kind"] == "error"]
    assert errors and "no reply" in errors[0]["message"]
    assert any(e["kind"] == "reconnect" for e in s.events())
    assert s.base["t_ns"].size > 250


def test_status_callback_reports(tmp_path: Path) -> None:
    seen: list[RecordStatus] = []
    record_fake(tmp_path / "s", 3.0, status=seen.append)
    assert len(seen) >= 2
    st = seen[-1]
    assert st.fps == pytest.approx(30.0, abs=1.5)
    assert st.offset_ms == pytest.approx(350.0, abs=0.5)
    assert st.frames >= 60 and st.rec_dropped == 0
    line = format_status(st)
    assert "fps" in line and "+350.0" in line and "free" in line


def test_drive_sends_velocity_commands(tmp_path: Path) -> None:
    w = FakeWorld()
    base = FakeBase(w)
    record_fake(tmp_path / "s", 2.0, world=w, base=base, drive="vel:0.2,0,0.1")
    assert len(base.commands) >= 15
    assert base.commands[0] == (0.2, 0.0, 0.1)


def test_camera_drops_are_counted_per_frame(tmp_path: Path) -> None:
    from tests.fakes.record_world import FakeCamera
    w = FakeWorld()
    out = record_fake(tmp_path / "s", 2.0, world=w, camera=FakeCamera(w, drop_every=10))
    fr = Session.open(out).frames
    assert fr["cam_dropped"][-1] >= 5
    assert np.all(np.diff(fr["cam_dropped"]) >= 0)
    assert np.all(fr["rec_dropped"] == 0)


def test_an_encoder_failure_stops_the_recording_and_keeps_the_files(tmp_path: Path) -> None:
    from tests.fakes.record_world import FakeCamera
    from youbotloc.types import Frame

    class BadCamera(FakeCamera):
        def next_frame(self, timeout_s: float = 1.0, *, after: int = -1) -> Frame | None:
            f = super().next_frame(timeout_s, after=after)
            if f is not None and f.seq == 20:
                return Frame(f.t_ns, f.clock, f.seq, np.zeros((0, 0, 3), np.uint8), "sim")
            return f
    w = FakeWorld()
    with pytest.raises(SessionError, match="stopped by an error"):
        record_fake(tmp_path / "s", 10.0, world=w, camera=BadCamera(w))
    s = Session.open(tmp_path / "s")
    assert s.finished and s.state == "error"
    assert 10 <= s.frames["t_ns"].size < 300
    assert any(e["kind"] == "error" and "encode" in e["message"] for e in s.events())


def test_a_device_that_fails_to_open_leaves_no_session(tmp_path: Path) -> None:
    from youbotloc.errors import DeviceIOError
    w = FakeWorld()

    class DeadBase(FakeBase):
        def open(self) -> None:
            raise DeviceIOError("no such port /dev/ttyUSB0")
    with pytest.raises(DeviceIOError, match="ttyUSB0"):
        record_fake(tmp_path / "s", 1.0, world=w, base=DeadBase(w))
    assert not (tmp_path / "s").exists()


def test_timesync_sim_without_a_simulated_pc_is_a_clear_error(tmp_path: Path) -> None:
    from tests.fakes.record_world import FakeArm, FakeCamera
    from youbotloc.errors import TimeSyncError
    from youbotloc.record.recorder import Devices, record_session
    from youbotloc.registry import DeviceContext
    w = FakeWorld()
    cfg = recorder_config()
    with pytest.raises(TimeSyncError, match="timesync.remote"):
        record_session(cfg, DeviceContext(cfg, w.clock), tmp_path / "s", 1.0,
                       devices=Devices(FakeBase(w), FakeArm(w), FakeCamera(w)))
    assert not (tmp_path / "s").exists()


def test_drive_route_leaves_a_self_driving_sim_base_alone(tmp_path: Path) -> None:
    w = FakeWorld()

    class SelfDriving(FakeBase):
        def describe(self) -> dict[str, object]:
            return {"plugin": "SimBase", "route": "shuttle"}
    base = SelfDriving(w)
    out = record_fake(tmp_path / "a", 1.0, world=w, base=base, drive="route")
    assert base.commands == []
    assert any(e["kind"] == "drive" for e in Session.open(out).events())
    w2 = FakeWorld()
    plain = FakeBase(w2)
    record_fake(tmp_path / "b", 1.0, world=w2, base=plain, drive="route")
    assert plain.commands and plain.commands[0] == (0.3, 0.0, 0.0)  # sim.speed_m_s forward


class _CorruptBase(FakeBase):
    """Every 5th reading has NaN odometry, every 7th a 1e300 x: a spoofed or broken link."""

    def read(self) -> BaseSample:
        import dataclasses
        s = super().read()
        if self.n % 5 == 0:
            return dataclasses.replace(s, odometry=dataclasses.replace(s.odometry,
                                                                      x=float("nan")))
        if self.n % 7 == 0:
            return dataclasses.replace(s, odometry=dataclasses.replace(s.odometry, x=1e300))
        return s


def test_non_finite_and_absurd_readings_are_refused_and_counted(tmp_path: Path) -> None:
    w = FakeWorld()
    out = record_fake(tmp_path / "s", 2.0, world=w, base=_CorruptBase(w))
    sess = Session.open(out)
    x = sess.base["x"] if "x" in sess.base else sess.base["odom_x"]
    assert np.all(np.isfinite(x)) and np.max(np.abs(x)) < 1e4  # none of them recorded
    counts = sess.meta["counts"]["rejected_readings"]
    n = sess.meta["counts"]["base_samples"] + sum(counts.values())
    # every reading is either recorded or refused, each refusal under its reason
    assert counts["base non_finite"] == n // 5
    assert counts["base absurd"] == n // 7 - n // 35
    events = (out / "events.jsonl").read_text()
    assert '"reason": "non_finite"' in events or "non_finite" in events


class _LinkBase(FakeBase):
    """A base whose link refused some datagrams (as a shim client reports them)."""

    def describe(self) -> dict[str, Any]:
        return {"plugin": "link", "stats": {"rejected": {"mac": self.n // 3}, "bad": self.n // 3}}


def test_the_drivers_link_statistics_at_the_end_go_into_the_session(tmp_path: Path) -> None:
    w = FakeWorld()
    base = _LinkBase(w)
    out = record_fake(tmp_path / "s", 1.0, world=w, base=base)
    meta = Session.open(out).meta
    assert meta["device_stats"]["base"]["rejected"]["mac"] == base.n // 3 > 0
    assert meta["devices"]["base"]["stats"]["rejected"]["mac"] < base.n // 3  # start: fewer


def test_a_base_that_never_answers_refuses_the_recording(tmp_path: Path) -> None:
    """Checked before anything is written: no session of frames without one base sample."""
    from tests.fakes.record_world import FakeBase, FakeWorld
    from youbotloc.errors import SessionError
    w = FakeWorld()
    with pytest.raises(SessionError, match="the base gives no sample.*fake base: no reply"):
        record_fake(tmp_path / "s", 1.0, world=w, base=FakeBase(w, fail_every=1))
    assert not (tmp_path / "s").exists()


def test_hd720_stereo_from_the_v4l2_driver_decodes_to_the_camera_images(tmp_path: Path) -> None:
    """Both 1280x720 eyes of a ZED side-by-side frame, through the V4L2 driver and the
    encoders (JPEG at the default quality): every stored file decodes to the eye's size and
    pixels close to what the camera saw."""
    import cv2

    from tests.fakes.cv2_capture import plug_zed
    from youbotloc.config import parse_mapping
    from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
    from youbotloc.registry import DeviceContext
    rng = np.random.default_rng(7)
    scenes = [cv2.GaussianBlur(rng.integers(0, 256, (720, 2560, 3), dtype=np.uint8), (0, 0), 3)
              for _ in range(2)]
    w = FakeWorld()
    bus, _, sys_root, dev_root = plug_zed(tmp_path / "root", w.clock, content=scenes)
    cam = V4l2Camera(parse_mapping(V4l2CameraConfig, {
        "device": "/dev/video0", "mode": "HD720", "fps": 60, "both_eyes": True}),
        DeviceContext(clock=w.clock), capture_factory=bus.capture, sysfs_root=sys_root,
        dev_root=dev_root)
    s = Session.open(record_fake(tmp_path / "s", 0.2, world=w, camera=cam))
    n = len(s.frames["file"])
    assert n >= 10 and s.meta["counts"]["right_frames"] == n
    assert set(s.frames["width"]) == {1280} and set(s.frames["height"]) == {720}
    for i in range(n):
        for path, half in ((s.frame_path(i), 0), (s.right_path(i), 1)):
            assert path is not None and path.suffix == ".jpg"
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            assert img is not None and img.shape == (720, 1280, 3)
            errors = sorted(float(np.abs(img.astype(np.int16)
                                         - sc[:, half * 1280:(half + 1) * 1280]).mean())
                            for sc in scenes)
            assert errors[0] < 3.0 < errors[1]  # the scene it shows, not the other one


@pytest.mark.parametrize("queue", [{"queue_frames": 2}, {"queue_s": 0.1, "fps": 20.0}],
                         ids=["queue_frames", "queue_s_at_the_cameras_rate"])
def test_encoders_that_fall_behind_in_real_time_drop_frames_and_count_them(
        tmp_path: Path, queue: dict[str, float]) -> None:
    """Load: the encoders stall (a slow disk) while the camera keeps delivering. In real time
    the bounded queue (``queue_frames: 2``, or ``queue_s: 0.1`` of a camera that negotiated
    20 fps: 2 frames) then refuses frames: each is dropped, counted in
    ``rec_dropped`` and noted (``rec_drop`` events); nothing waits and memory stays bounded.
    Deterministic: the camera delivers each frame only once the recorder took the previous
    one, and frame 1 only once the encoder is stuck on frame 0."""
    import threading

    from youbotloc.clock import MonotonicClock
    from youbotloc.drivers.camera.base import Captured, ThreadedCamera
    from youbotloc.record.clocksync import ClockLink
    from youbotloc.record.recorder import Devices, record_session
    from youbotloc.registry import DeviceContext
    from youbotloc.writers import FileSystem

    stuck, release = threading.Event(), threading.Event()

    class SlowDisk(FileSystem):
        def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
            if path.parent.name == fmt.FRAMES_DIR:
                stuck.set()
                release.wait(10.0)
            super().write_file(path, data, write_out=write_out)

    class Burst(ThreadedCamera):
        def __init__(self, n: int) -> None:
            super().__init__(None, clock=MonotonicClock())
            self.n, self.k = n, 0
            self._lockstep = True

        def describe(self) -> dict[str, Any]:
            return {"plugin": "Burst", "width": 32, "height": 24, "fps": fps}

        def _connect(self) -> None:
            pass

        def _disconnect(self) -> None:
            pass

        def _capture(self) -> Captured | None:
            if self.k == 1:
                stuck.wait(10.0)
            if self.k == self.n:
                release.set()
                return None
            self.k += 1
            return Captured(np.full((24, 32, 3), self.k, np.uint8), self.clock.now_ns(), "sim")

    fps = queue.pop("fps", None)
    cfg = recorder_config(**queue, encode_workers=1)
    clock = MonotonicClock()
    out = record_session(cfg, DeviceContext(cfg, clock), tmp_path / "s", 30.0,
                         devices=Devices(camera=Burst(10)), clock_link=ClockLink(None, clock),
                         fs=SlowDisk(), base=False, arm=False)
    s = Session.open(out)
    counts = s.meta["counts"]
    # frame 0 in the stuck encoder, 1 and 2 in the queue; 3..8 found it full. The last frame
    # (9) races the end of the stream, which releases the disk: it is either refused too or
    # queued behind the drained ones. Either way every frame is stored or counted, once.
    seq = list(s.frames["seq"])
    assert seq in ([0, 1, 2], [0, 1, 2, 9]), seq
    assert counts["frames"] == len(seq) and counts["frames"] + counts["rec_dropped"] == 10
    assert list(s.frames["rec_dropped"])[:3] == [0, 0, 0]
    drops = [e for e in s.events() if e["kind"] == "rec_drop"]
    assert [e["total"] for e in drops] == [1]
    assert s.state == "finished" and s.meta["stop_reason"] == "camera_end"
