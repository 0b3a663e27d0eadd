"""The live loop: newest-frame processing, drops without backlog, latency, systemd notify,
SIGTERM, the pose guard and odometry fusion (with scripted devices from conftest).

Every run is on a :class:`~youbotloc.clock.VirtualClock` with a camera on that clock: frames
at 50 fps captured at 1, 21, 41 ... ms, each taken exactly 1 ms after its capture (the camera's
2 ms poll), and a model whose compute time is slept on the clock. Counts, rates and latencies
are then exact, worked out by hand in each test. Real time bounds the runs only (timeout).
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fakes.notify_socket import NotifySocket
from tests.infer.conftest import (
    VIEWING,
    LineBase,
    NumberedCamera,
    ScriptArm,
    ValueBackend,
    frame_value,
    value_facts,
    value_model,
)
from youbotloc.clock import Clock, MonotonicClock, VirtualClock
from youbotloc.config import loads_config
from youbotloc.errors import DeviceTimeoutError, ModelError, SafetyError
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.notify import Notifier
from youbotloc.infer.runtime import Runtime
from youbotloc.infer.sinks import JsonLinesSink
from youbotloc.signals import stop_on_signals
from youbotloc.types import PoseEstimate

pytestmark = pytest.mark.timeout(60)  # a safety net: no assertion depends on real time

MS = 1_000_000

BASE_YAML = """
runtime:
  pose_guard: {mode: off}
  status_interval_s: 0.2
  fusion: {enabled: false}
"""


def cfg_with(extra: str = "") -> Any:
    text = BASE_YAML
    if extra:
        import yaml
        base = yaml.safe_load(BASE_YAML)
        over = yaml.safe_load(extra)
        for k, v in over.get("runtime", {}).items():
            if isinstance(v, dict) and isinstance(base["runtime"].get(k), dict):
                base["runtime"][k].update(v)
            else:
                base["runtime"][k] = v
        text = yaml.safe_dump(base)
    return loads_config(text, "test.yaml")


class Collect:
    def __init__(self) -> None:
        self.poses: list[PoseEstimate] = []
        self.lock = threading.Lock()

    def __call__(self, p: PoseEstimate) -> None:
        with self.lock:
            self.poses.append(p)

    def of(self, source: str) -> list[PoseEstimate]:
        with self.lock:
            return [p for p in self.poses if p.source == source]


def make_rt(cfg: Any, model: RuntimeModel | None = None, camera: Any = None, *,
            clock: Clock | None = None, on_pose: Any = None, **kw: Any
            ) -> tuple[Runtime, Collect]:
    """A runtime on ``clock`` (default: a new VirtualClock at 0) with a 50 fps camera on it."""
    clock = clock if clock is not None else VirtualClock()
    col = on_pose if on_pose is not None else Collect()
    rt = Runtime(cfg, clock, model or value_model(), camera or NumberedCamera(clock),
                 kw.pop("sinks", []), on_pose=col, notifier=kw.pop("notifier", Notifier({})),
                 **kw)
    return rt, col


def test_every_pose_comes_from_its_frame_with_capture_time_and_latency(tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    sink = JsonLinesSink(JsonLinesSink.Config(path=str(out)))
    rt, col = make_rt(cfg_with(), sinks=[sink])
    s = rt.run(seconds=0.6)
    # frame k is captured at 1 + 20k ms and taken at 2 + 20k ms; the run starts when the first
    # is taken (2 ms) and ends at 602 ms, after frame 30: 31 poses, none dropped
    assert s.stop_reason == "time"
    assert [p.frame_seq for p in col.poses] == list(range(31))
    for p in col.poses:
        assert p.source == "cnn" and p.clock == "host_mono"
        assert p.t_ns == (1 + 20 * p.frame_seq) * MS  # the capture time
        assert p.latency_ns == 1 * MS  # taken and published 1 ms after capture
        assert p.x == pytest.approx(frame_value(p.frame_seq) / 255.0, abs=1e-5)
        assert p.y == pytest.approx(-p.x, abs=1e-6) and p.yaw == pytest.approx(math.radians(10))
    assert s.poses == s.frames_seen == 31 and s.dropped_stale == 0
    assert s.seconds == pytest.approx(0.6)
    assert s.fps == pytest.approx(31 / 0.6)
    assert s.latency_mean_ms == s.latency_p50_ms == s.latency_p95_ms == s.latency_max_ms \
        == pytest.approx(1.0)
    # offline (virtual time) the sink writes every pose on the runtime's thread
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert sink.dropped == 0 and [r["frame_seq"] for r in rows] == list(range(31))


def test_a_slow_model_drops_stale_frames_instead_of_lagging() -> None:
    clock = VirtualClock()
    rt, col = make_rt(cfg_with(), value_model(delay_s=0.04, clock=clock), clock=clock)
    s = rt.run(seconds=1.0)
    # 40 ms per call on a 20 ms camera: frame 0 is taken at 2 ms and published at 42; then the
    # newest frame is taken at once each time (frames 2, 4, ...: the odd ones are dropped), so
    # every latency is one model call plus the 1 ms to the take, and no queue builds up. Poses
    # at 42, 82, ... 1002 ms: 25.
    assert [p.frame_seq for p in col.poses] == list(range(0, 50, 2))
    assert all(p.latency_ns == 41 * MS for p in col.poses)
    assert s.poses == 25 and s.dropped_stale == 24 and s.frames_seen == 25
    assert s.fps == pytest.approx(25.0)
    assert s.latency_p95_ms == s.latency_max_ms == pytest.approx(41.0)


def test_the_grab_thread_on_a_real_clock_counts_every_frame_it_did_not_run() -> None:
    """``runtime.overlap`` (real time only: the grab thread times itself on the wall clock).
    No rate is asserted; what must hold whatever the timing is asserted."""
    clock = MonotonicClock()
    rt, col = make_rt(cfg_with("runtime: {overlap: true}"), value_model(delay_s=0.02),
                      NumberedCamera(clock, fps=100), clock=clock)
    s = rt.run(seconds=0.5)
    seqs = [p.frame_seq for p in col.poses]
    assert s.stop_reason == "time" and len(seqs) == s.poses > 0
    assert seqs == sorted(set(seqs))  # never the same frame twice, never out of order
    for p in col.poses:
        assert p.x == pytest.approx(frame_value(p.frame_seq) / 255.0, abs=1e-5)
    # every frame between the first and the last pose that did not give one was counted
    assert s.dropped_stale >= seqs[-1] - seqs[0] + 1 - len(seqs)
    # every frame taken was run or counted (one prepared and one in the mailbox may be left)
    assert s.poses <= s.frames_seen <= s.poses + s.dropped_stale + 2


def test_notify_ready_after_first_pose_watchdog_status_stopping(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify", watchdog_usec=200_000)
    try:
        rt, col = make_rt(cfg_with(), notifier=Notifier(sock.env))
        s = rt.run(seconds=1.2)
        assert sock.wait_for("STOPPING") is not None
    finally:
        sock.close()
    keys = [list(m) for _, m in sock.messages]
    ready = keys.index(["READY", "STATUS"])
    assert sock.messages[ready][1]["STATUS"] == "running: value on cpu"  # Backend.describe()
    # after READY (first pose, 2 ms): WATCHDOG every 100 ms (half of WATCHDOG_USEC) from 2 to
    # 1202 ms, STATUS every 200 ms after each second one, then STOPPING
    after = ["".join(k) for k in keys[ready + 1:]]
    assert after == ["WATCHDOG"] + ["WATCHDOG", "WATCHDOG", "STATUS"] * 6 + ["STOPPING"]
    status = [m["STATUS"] for _, m in sock.messages[ready + 1:] if "STATUS" in m]
    # each window has 10 poses in 0.2 s at 1 ms
    assert status == ["50.0 fps, latency 1.0 ms (p95 1.0), 0 stale dropped, model "
                      "abababababab"] * 6
    assert s.poses == 61  # 2, 22, ... 1202 ms


def test_sigterm_stops_cleanly(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify")
    clock = VirtualClock()
    cam = NumberedCamera(clock)
    ev = threading.Event()

    class KillAtTenth(Collect):
        def __call__(self, p: PoseEstimate) -> None:
            super().__call__(p)
            if len(self.poses) == 10:
                os.kill(os.getpid(), signal.SIGTERM)

    rt, col = make_rt(cfg_with(), camera=cam, clock=clock, notifier=Notifier(sock.env),
                      stop_event=ev, on_pose=KillAtTenth())
    try:
        with stop_on_signals(ev):
            s = rt.run()  # no time limit: only the signal ends it
        assert sock.wait_for("STOPPING") is not None
    finally:
        sock.close()
    assert s.stop_reason == "stopped" and s.poses == len(col.poses) == 10
    assert cam.closed == 1
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_pose_guard_refuses_to_start_off_the_viewing_pose() -> None:
    clock = VirtualClock()
    arm = ScriptArm((2.9496, 0.95, -1.85, 3.25, 2.9234), clock)
    rt, col = make_rt(cfg_with("runtime: {pose_guard: {mode: refuse}}"),
                      RuntimeModel(ValueBackend(), value_facts(arm_pose=VIEWING)), arm=arm,
                      clock=clock)
    with pytest.raises(SafetyError, match=r"arm_joint_2 off by \+0.3000 rad.*arm-pose go viewing"):
        rt.run(seconds=0.3)
    assert col.poses == []


def test_pose_guard_withholds_poses_while_the_arm_is_away() -> None:
    clock = VirtualClock()
    arm = ScriptArm(VIEWING, clock, away=(300 * MS, 600 * MS),
                    q_away=(2.9496, 0.65, -1.5, 3.25, 2.9234))
    cfg = cfg_with("runtime: {pose_guard: {mode: refuse, check_interval_s: 0.02}}")
    rt, col = make_rt(cfg, RuntimeModel(ValueBackend(), value_facts(arm_pose=VIEWING)),
                      arm=arm, clock=clock)
    s = rt.run(seconds=0.9)
    # poses at 2 + 20k ms, the guard looks after each: it sees the arm away at 302 ms and back
    # at 602, so the poses of 322 ... 602 ms are withheld (15 of 46)
    assert s.poses == 46 and s.guard_blocked == 15
    published = [p.frame_seq for p in col.poses]
    assert published == list(range(16)) + list(range(31, 46))


def test_pose_guard_warn_mode_keeps_publishing() -> None:
    clock = VirtualClock()
    arm = ScriptArm((0.1,) * 5, clock)
    rt, col = make_rt(cfg_with("runtime: {pose_guard: {mode: warn}}"),
                      RuntimeModel(ValueBackend(), value_facts(arm_pose=VIEWING)), arm=arm,
                      clock=clock)
    s = rt.run(seconds=0.3)
    assert s.guard_blocked == 0 and len(col.poses) == s.poses == 16


class TruthBackend(ValueBackend):
    """The true map pose now (robot on +x at base speed, map = odom shifted by OFFSET)."""

    OFFSET = (3.0, 1.0)

    def __init__(self, base: LineBase, outlier_every: int = 0) -> None:
        super().__init__()
        self.base, self.outlier_every = base, outlier_every

    def infer(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        now = self.base.clock.now_ns()
        t0 = self.base.t0 if self.base.t0 is not None else now
        odom_x = self.base.speed * (now - t0) / 1e9
        mx, my = odom_x + self.OFFSET[0], self.OFFSET[1]
        if self.outlier_every and self.calls % self.outlier_every == 0:
            mx += 4.0
        return np.array([[mx * 100.0, my * 100.0, 0.0]], np.float32)


@pytest.mark.parametrize("outliers", [0, 7])
def test_fusion_publishes_smooth_poses_at_odometry_rate(outliers: int) -> None:
    clock = VirtualClock()
    base = LineBase(speed=0.5, clock=clock)
    cfg = cfg_with("runtime: {fusion: {enabled: true, odom_rate_hz: 100}}")
    model = RuntimeModel(TruthBackend(base, outliers), value_facts())
    rt, col = make_rt(cfg, model, base=base, fusion=True, clock=clock)
    s = rt.run(seconds=1.0)
    fused = col.of("fused")
    # odometry at 0, 10, 20 ... ms; the first CNN fix (2 ms) starts the filter, so every
    # sample from 10 ms to the end of the run (1002 ms) gives a fused pose: 100
    assert [p.t_ns for p in fused] == [k * 10 * MS for k in range(1, 101)]
    assert s.fused == 100
    assert len(col.of("cnn")) == s.poses == 51  # raw poses still published
    for p in fused[5:]:
        truth_x = base.speed * p.t_ns / 1e9 + TruthBackend.OFFSET[0]
        assert p.x == pytest.approx(truth_x, abs=0.01)
        assert p.y == pytest.approx(TruthBackend.OFFSET[1], abs=0.01)
    steps = np.abs(np.diff([p.x for p in fused]))
    assert steps.max() < 0.1  # smooth: an outlier never moves the output
    # every 7th model output is 4 m off: calls 7, 14, ... 49 of 51, each refused by the gate
    assert s.rejected_fixes == (7 if outliers else 0)
    assert fused[-1].covariance[0] < 0.1 ** 2


def test_publish_raw_off_leaves_only_fused() -> None:
    clock = VirtualClock()
    base = LineBase(speed=0.0, clock=clock)
    cfg = cfg_with("runtime: {publish_raw: false, fusion: {enabled: true}}")
    model = RuntimeModel(TruthBackend(base), value_facts())
    rt, col = make_rt(cfg, model, base=base, fusion=True, clock=clock)
    s = rt.run(seconds=0.4)
    assert col.of("cnn") == [] and s.poses == 21
    assert len(col.of("fused")) == s.fused > 0


def test_a_camera_that_stops_delivering_ends_the_run() -> None:
    clock = VirtualClock()
    rt, col = make_rt(cfg_with("runtime: {stall_timeout_s: 0.3}"),
                      camera=NumberedCamera(clock, stop_after=5), clock=clock)
    with pytest.raises(DeviceTimeoutError, match="no frame for 0.3 s"):
        rt.run(seconds=5)
    # frames 0-4 (taken until 82 ms); waits of 0.25 s end at 332 and 582 ms: the second is
    # more than 0.3 s after the last frame
    assert [p.frame_seq for p in col.poses] == [0, 1, 2, 3, 4]
    assert clock.now_ns() >= 582 * MS


def test_a_model_for_another_camera_is_refused() -> None:
    clock = VirtualClock()
    rt, col = make_rt(cfg_with(), camera=NumberedCamera(clock, size=(672, 376)), clock=clock)
    with pytest.raises(ModelError, match="trained on 64x36"):
        rt.run(seconds=0.3)
    assert col.poses == []


def test_no_frame_at_all() -> None:
    clock = VirtualClock()
    rt, _ = make_rt(cfg_with(), camera=NumberedCamera(clock, stop_after=0), clock=clock)
    rt.first_frame_timeout_s = 0.2
    with pytest.raises(DeviceTimeoutError, match="no frame in"):
        rt.run(seconds=1)


def test_recorded_stamps_keep_their_time_and_latency_counts_from_receipt() -> None:
    """Frames carrying recorded capture times (a replay with ``timestamps: source``), long
    before the clock's now: the latency counts from when each frame was taken."""
    clock = VirtualClock(1000 * 10**9)
    cam = NumberedCamera(clock, stamp=lambda seq, t: 1_000_000 + seq)
    rt, col = make_rt(cfg_with(), value_model(delay_s=0.004, clock=clock), cam, clock=clock)
    s = rt.run(seconds=0.3)
    assert s.poses == len(col.poses) == 16
    assert all(p.t_ns == 1_000_000 + p.frame_seq for p in col.poses)
    assert all(p.latency_ns == 4 * MS for p in col.poses)  # the model call only


def test_the_wrong_eye_is_refused() -> None:
    clock = VirtualClock()
    rt, col = make_rt(cfg_with(), camera=NumberedCamera(clock, meta={"eye": "right"}),
                      clock=clock)
    with pytest.raises(ModelError, match="left eye but the camera gives the right eye"):
        rt.run(seconds=0.3)
    assert col.poses == []


def test_camera_labelled_model_publishes_base_poses() -> None:
    """A model trained on camera poses (the thesis's TF step) is moved back to base_link with
    the training data's T_base_cam, so fusion with odometry and ROS get the base pose."""
    from youbotloc.config.arm import DEFAULT_POSES
    from youbotloc.types import Pose2D
    from youbotloc.youbot.kinematics import (
        base_to_camera_2d,
        camera_in_base,
        camera_pose_2d,
        mount_transform,
    )

    t_bc = camera_in_base(DEFAULT_POSES["viewing"], mount_transform((0, 0, 0.1), (0, 0, 0)))
    model = RuntimeModel(ValueBackend(0.0), value_facts(
        label_frame="camera", camera_in_base=tuple(t_bc.ravel())))
    rt, col = make_rt(cfg_with(), model=model)
    s = rt.run(seconds=0.3)
    assert len(col.poses) == s.poses == 16
    off = camera_pose_2d(t_bc)
    assert off.x > 0.3  # the camera sits well ahead of the base centre
    for p in col.poses:
        cam_x = frame_value(p.frame_seq) / 255.0  # what the value model said (camera pose)
        again = base_to_camera_2d(Pose2D(p.x, p.y, p.yaw), t_bc)
        assert again.x == pytest.approx(cam_x, abs=1e-6)
        assert again.y == pytest.approx(-cam_x, abs=1e-6)
        assert again.yaw == pytest.approx(math.radians(10), abs=1e-6)
        assert math.hypot(p.x - cam_x, p.y + cam_x) == pytest.approx(math.hypot(off.x, off.y),
                                                                     abs=1e-6)


class LosingCamera(NumberedCamera):
    """A camera that reports a loss and a return (its own events, as the V4L2 driver does)
    after frame 10, then goes quiet after frame 20."""

    def _capture(self) -> Any:
        if self.n == 10:
            self._event("disconnected", "device gone: /dev/video0")
            self._event("reconnected", "back on /dev/video0", gap_ns=40 * MS)
        return super()._capture()


def test_the_runs_events_hold_the_cameras_events_and_a_failed_runs_error(
        tmp_path: Path) -> None:
    clock = VirtualClock()
    events = tmp_path / "events.jsonl"
    cam = LosingCamera(clock, stop_after=20)
    rt, col = make_rt(cfg_with(f"runtime: {{stall_timeout_s: 0.3, events: '{events}'}}"),
                      camera=cam, clock=clock)
    with pytest.raises(DeviceTimeoutError):
        rt.run(seconds=5)
    ev = [json.loads(line) for line in events.read_text().splitlines()]
    kinds = [e["kind"] for e in ev]
    assert kinds == ["start", "camera_disconnected", "camera_reconnected", "error", "stop"]
    lost, back = ev[1], ev[2]
    assert lost["message"] == "camera: device gone: /dev/video0" and lost["level"] == "warning"
    assert back["gap_s"] == 0.04 and back["level"] == "info"
    assert lost["camera_clock"] == lost["clock"] == clock.name
    assert ev[3]["error"] == "DeviceTimeoutError" and ev[4]["poses"] == 20
