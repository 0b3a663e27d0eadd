"""The live loop: newest-frame processing, drops without backlog, latency, systemd notify,
SIGTERM, the pose guard and odometry fusion (with scripted devices from conftest)."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fakes.notify_socket import NotifySocket
from tests.infer.conftest import (
    LineBase,
    NumberedCamera,
    ScriptArm,
    ValueBackend,
    frame_value,
    value_facts,
    value_model,
)
from youbotloc.clock import MonotonicClock
from youbotloc.config import loads_config
from youbotloc.errors import DeviceTimeoutError, ModelError, SafetyError
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.notify import Notifier
from youbotloc.infer.runtime import Runtime
from youbotloc.infer.sinks import JsonLinesSink
from youbotloc.signals import stop_on_signals
from youbotloc.types import PoseEstimate

pytestmark = pytest.mark.timeout(60)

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
        self.t_first: float | None = None
        self.lock = threading.Lock()

    def __call__(self, p: PoseEstimate) -> None:
        with self.lock:
            if self.t_first is None:
                self.t_first = time.monotonic()
            self.poses.append(p)

    def of(self, source: str) -> list[PoseEstimate]:
        with self.lock:
            return [p for p in self.poses if p.source == source]


def make_rt(cfg: Any, model: RuntimeModel | None = None, camera: Any = None, **kw: Any
            ) -> tuple[Runtime, Collect]:
    col = Collect()
    rt = Runtime(cfg, MonotonicClock(), model or value_model(), camera or NumberedCamera(),
                 kw.pop("sinks", []), on_pose=col, notifier=kw.pop("notifier", Notifier({})),
                 **kw)
    return rt, col


def test_every_pose_comes_from_its_frame_with_capture_time_and_latency(tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    sink = JsonLinesSink(JsonLinesSink.Config(path=str(out)))
    rt, col = make_rt(cfg_with(), sinks=[sink])
    s = rt.run(seconds=0.6)
    assert s.stop_reason == "time"
    assert s.poses == len(col.poses) >= 20
    for p in col.poses:
        assert p.source == "cnn" and p.clock == "host_mono"
        assert p.x == pytest.approx(frame_value(p.frame_seq) / 255.0, abs=1e-5)
        assert p.y == pytest.approx(-p.x, abs=1e-6) and p.yaw == pytest.approx(math.radians(10))
        assert 0 < p.latency_ns < 100_000_000
    seqs = [p.frame_seq for p in col.poses]
    assert seqs == sorted(set(seqs))  # never the same frame twice, never out of order
    # every frame between the first and the last pose that was skipped is counted (frames
    # grabbed as the run ended are neither processed nor dropped)
    assert s.dropped_stale >= seqs[-1] - seqs[0] + 1 - len(seqs)
    assert s.poses <= s.frames_seen <= s.poses + s.dropped_stale + 2
    assert 0 < s.latency_p50_ms <= s.latency_p95_ms <= s.latency_max_ms < 100
    assert 0 < s.latency_mean_ms <= s.latency_max_ms
    assert s.fps > 30
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) + sink.dropped == s.poses
    assert rows[-1]["frame_seq"] == seqs[-1]


@pytest.mark.parametrize("overlap", [True, False])
def test_a_slow_model_drops_stale_frames_instead_of_lagging(overlap: bool) -> None:
    model = value_model(delay_s=0.04)
    rt, col = make_rt(cfg_with(f"runtime: {{overlap: {str(overlap).lower()}}}"), model)
    s = rt.run(seconds=1.0)
    assert 12 <= s.poses <= 30
    assert s.dropped_stale >= 40
    # the latency stays one model call plus at most a frame or two: no queue builds up
    assert s.latency_p95_ms < 200  # a queue would reach ~750 ms by the end of this second
    late = [p.latency_ns for p in col.poses[-5:]]
    assert max(late) < 200_000_000


def test_notify_ready_after_first_pose_watchdog_status_stopping(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify", watchdog_usec=200_000)
    try:
        rt, col = make_rt(cfg_with(), notifier=Notifier(sock.env))
        s = rt.run(seconds=1.2)
        assert sock.wait_for("STOPPING") is not None
    finally:
        sock.close()
    ready = sock.with_key("READY")
    assert len(ready) == 1 and col.t_first is not None and ready[0][0] >= col.t_first
    assert "onnx" in ready[0][1]["STATUS"] or "value" in ready[0][1]["STATUS"]
    wd = [t for t, _ in sock.with_key("WATCHDOG")]
    assert 7 <= len(wd) <= 16  # every 100 ms (half of WATCHDOG_USEC) for 1.2 s
    gaps = np.diff(wd)
    assert gaps.max() < 0.5 and np.median(gaps) == pytest.approx(0.1, abs=0.05)
    status = [m["STATUS"] for _, m in sock.messages if "STATUS" in m and "READY" not in m]
    assert len(status) >= 3 and "fps" in status[-1] and "latency" in status[-1]
    assert list(sock.messages[-1][1]) == ["STOPPING"]
    assert s.poses > 0


def test_sigterm_stops_cleanly(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify")
    cam = NumberedCamera()
    ev = threading.Event()
    rt, _ = make_rt(cfg_with(), camera=cam, notifier=Notifier(sock.env), stop_event=ev)

    def kill() -> None:
        if sock.wait_for("READY", 10):
            time.sleep(0.2)
            os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=kill, daemon=True).start()
    try:
        t0 = time.monotonic()
        with stop_on_signals(ev):
            s = rt.run()  # no time limit: only the signal ends it
        assert time.monotonic() - t0 < 5
    finally:
        sock.close()
    assert s.stop_reason == "stopped" and s.poses > 5
    assert sock.with_key("STOPPING")
    assert cam.closed == 1
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_pose_guard_refuses_to_start_off_the_viewing_pose() -> None:
    ref = (2.9496, 0.65, -1.85, 3.25, 2.9234)
    arm = ScriptArm((2.9496, 0.95, -1.85, 3.25, 2.9234))
    rt, col = make_rt(cfg_with("runtime: {pose_guard: {mode: refuse}}"),
                      RuntimeModel(ValueBackend(), value_facts(arm_pose=ref)), arm=arm)
    with pytest.raises(SafetyError, match=r"arm_joint_2 off by \+0.3000 rad.*arm-pose go viewing"):
        rt.run(seconds=0.3)
    assert col.poses == []


def test_pose_guard_withholds_poses_while_the_arm_is_away() -> None:
    ref = (2.9496, 0.65, -1.85, 3.25, 2.9234)
    arm = ScriptArm(ref)
    cfg = cfg_with("runtime: {pose_guard: {mode: refuse, check_interval_s: 0.02}}")
    rt, col = make_rt(cfg, RuntimeModel(ValueBackend(), value_facts(arm_pose=ref)), arm=arm)

    def bump() -> None:
        time.sleep(0.3)
        arm.q = (2.9496, 0.65, -1.5, 3.25, 2.9234)
        time.sleep(0.3)
        arm.q = ref
    threading.Thread(target=bump, daemon=True).start()
    s = rt.run(seconds=0.9)
    assert s.guard_blocked >= 10
    assert len(col.poses) == s.poses - s.guard_blocked
    assert len(col.poses) >= 20  # before and after the excursion


def test_pose_guard_warn_mode_keeps_publishing() -> None:
    ref = (2.9496, 0.65, -1.85, 3.25, 2.9234)
    arm = ScriptArm((0.1,) * 5)
    rt, col = make_rt(cfg_with("runtime: {pose_guard: {mode: warn}}"),
                      RuntimeModel(ValueBackend(), value_facts(arm_pose=ref)), arm=arm)
    s = rt.run(seconds=0.3)
    assert s.guard_blocked == 0 and len(col.poses) == s.poses > 0


class TruthBackend(ValueBackend):
    """The true map pose now (robot on +x at base speed, map = odom shifted by OFFSET)."""

    OFFSET = (3.0, 1.0)

    def __init__(self, base: LineBase, outlier_every: int = 0) -> None:
        super().__init__()
        self.base, self.outlier_every = base, outlier_every

    def infer(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        t0 = self.base.t0 if self.base.t0 is not None else time.monotonic_ns()
        odom_x = self.base.speed * (time.monotonic_ns() - t0) / 1e9
        mx, my = odom_x + self.OFFSET[0], self.OFFSET[1]
        if self.outlier_every and self.calls % self.outlier_every == 0:
            mx += 4.0
        return np.array([[mx * 100.0, my * 100.0, 0.0]], np.float32)


@pytest.mark.parametrize("outliers", [0, 7])
def test_fusion_publishes_smooth_poses_at_odometry_rate(outliers: int) -> None:
    base = LineBase(speed=0.5)
    cfg = cfg_with("runtime: {fusion: {enabled: true, odom_rate_hz: 100}}")
    model = RuntimeModel(TruthBackend(base, outliers), value_facts())
    rt, col = make_rt(cfg, model, NumberedCamera(fps=30), base=base, fusion=True)
    s = rt.run(seconds=1.0)
    fused = col.of("fused")
    assert s.fused == len(fused) >= 60
    assert len(col.of("cnn")) == s.poses  # raw poses still published
    for p in fused[5:]:
        t0 = base.t0 or 0
        truth_x = base.speed * (p.t_ns - t0) / 1e9 + TruthBackend.OFFSET[0]
        assert p.x == pytest.approx(truth_x, abs=0.05)
        assert p.y == pytest.approx(TruthBackend.OFFSET[1], abs=0.05)
    steps = np.abs(np.diff([p.x for p in fused]))
    assert steps.max() < 0.1  # smooth: an outlier never moves the output
    if outliers:
        assert s.rejected_fixes >= 2
    else:
        assert s.rejected_fixes == 0
    assert fused[-1].covariance[0] < 0.1 ** 2


def test_publish_raw_off_leaves_only_fused() -> None:
    base = LineBase(speed=0.0)
    cfg = cfg_with("runtime: {publish_raw: false, fusion: {enabled: true}}")
    model = RuntimeModel(TruthBackend(base), value_facts())
    rt, col = make_rt(cfg, model, base=base, fusion=True)
    rt.run(seconds=0.4)
    assert col.of("cnn") == [] and len(col.of("fused")) > 5


def test_a_camera_that_stops_delivering_ends_the_run() -> None:
    rt, col = make_rt(cfg_with("runtime: {stall_timeout_s: 0.3}"),
                      camera=NumberedCamera(stop_after=5))
    with pytest.raises(DeviceTimeoutError, match="no frame for 0.3 s"):
        rt.run(seconds=5)
    assert 1 <= len(col.poses) <= 5


def test_a_model_for_another_camera_is_refused() -> None:
    rt, col = make_rt(cfg_with(), camera=NumberedCamera(size=(672, 376)))
    with pytest.raises(ModelError, match="trained on 64x36"):
        rt.run(seconds=0.3)
    assert col.poses == []


def test_no_frame_at_all() -> None:
    rt, _ = make_rt(cfg_with(), camera=NumberedCamera(stop_after=0))
    rt.first_frame_timeout_s = 0.2
    with pytest.raises(DeviceTimeoutError, match="no frame in"):
        rt.run(seconds=1)


class OldStampCamera(NumberedCamera):
    """Frames carrying recorded capture times (a replay with ``timestamps: source``)."""

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Any:
        import dataclasses
        f = super().latest(timeout_s, newer_than=newer_than)
        return None if f is None else dataclasses.replace(f, t_ns=1_000_000 + f.seq,
                                                          meta={"eye": "left"})


def test_recorded_stamps_keep_their_time_and_latency_counts_from_receipt() -> None:
    rt, col = make_rt(cfg_with(), camera=OldStampCamera())
    rt.run(seconds=0.3)
    assert col.poses and all(p.t_ns == 1_000_000 + p.frame_seq for p in col.poses)
    assert all(0 < p.latency_ns < 100_000_000 for p in col.poses)


def test_the_wrong_eye_is_refused() -> None:
    class RightEye(NumberedCamera):
        def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Any:
            import dataclasses
            f = super().latest(timeout_s, newer_than=newer_than)
            return None if f is None else dataclasses.replace(f, meta={"eye": "right"})
    rt, col = make_rt(cfg_with(), camera=RightEye())
    with pytest.raises(ModelError, match="left eye but the camera gives the right eye"):
        rt.run(seconds=0.3)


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
    rt.run(seconds=0.3)
    assert col.poses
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
