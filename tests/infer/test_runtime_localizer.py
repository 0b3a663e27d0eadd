"""The geometric localizer in the runtime, on a virtual clock: its own thread on the newest
frame, priors from the fusion at capture time, counting by reason, staleness, path labels, the
finite-number gate, and the camera offset warning.

The camera (:class:`~tests.infer.conftest.NumberedCamera`) and the base run on the injected
:class:`~youbotloc.clock.VirtualClock`; the localizer is scripted and reports its compute time,
which the runtime charges to virtual time. Nothing here sleeps for real.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.infer.conftest import LineBase, NumberedCamera, ValueBackend, seq_of, value_facts
from youbotloc.clock import VirtualClock
from youbotloc.config import loads_config
from youbotloc.infer.backends import RuntimeModel
from youbotloc.infer.notify import Notifier
from youbotloc.infer.runtime import Runtime
from youbotloc.infer.sinks import JsonLinesSink
from youbotloc.localize.api import GeometricFix
from youbotloc.types import BaseSample, Odometry, Pose2D, PoseEstimate, WheelState

pytestmark = pytest.mark.timeout(60)

FPS = 30.0
SPEED = 0.5              # m/s along +x in odom
OFFSET = (3.0, 1.0)      # map = odom shifted by this
T0 = 1_000_000_000_000   # virtual start (host_mono)


def truth_x(t_ns: int, t0: int) -> float:
    return SPEED * (t_ns - t0) / 1e9 + OFFSET[0]


class SeqTruthBackend(ValueBackend):
    """The CNN: the true map pose of the frame's capture time, plus ``bias_m`` on x."""

    def __init__(self, cam: NumberedCamera, base: LineBase, bias_m: float = 0.0) -> None:
        super().__init__()
        self.cam, self.base, self.bias_m = cam, base, bias_m

    def infer(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        seq = int(round(float(x.mean()) * 255.0)) - 20
        mx = truth_x(self.cam.t_of(seq), self.base.t0 or self.cam.t0) + self.bias_m
        return np.array([[mx * 100.0, OFFSET[1] * 100.0, 0.0]], np.float32)


class ScriptedLocalizer:
    """A :class:`~youbotloc.localize.api.Localizer` that answers from a script.

    ``script(call_index, seq, prior)`` gives the fix; every call is recorded as
    ``(seq, prior, prior_cov)``.
    """

    label_frame = "base"
    sha256 = "0" * 64
    #: the frame size the "map" was built from; (0, 0): any
    image_size: tuple[int, int] = (0, 0)

    def __init__(self, script: Callable[[int, int, Pose2D | None], GeometricFix],
                 image_size: tuple[int, int] | None = None) -> None:
        self.script = script
        self.calls: list[tuple[int, Pose2D | None, np.ndarray | None]] = []
        self.lock = threading.Lock()
        if image_size is not None:
            self.image_size = image_size

    def close(self) -> None:
        pass

    def localize(self, image_bgr: np.ndarray, *, prior: Pose2D | None = None,
                 prior_cov: np.ndarray | None = None) -> GeometricFix:
        seq = seq_of(image_bgr)
        with self.lock:
            i = len(self.calls)
            self.calls.append((seq, prior, prior_cov))
        return self.script(i, seq, prior)


def exact(cam: NumberedCamera, base: LineBase, compute_ms: float = 100.0,
          cov: float = 1e-6) -> Callable[[int, int, Pose2D | None], GeometricFix]:
    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        x = truth_x(cam.t_of(seq), base.t0 or cam.t0)
        return GeometricFix(True, None, Pose2D(x, OFFSET[1], 0.0), np.eye(3) * cov,
                            inliers=900, matches=1200, compute_ms=compute_ms)
    return script


def reject(reason: str, compute_ms: float = 100.0) -> GeometricFix:
    return GeometricFix(False, reason, compute_ms=compute_ms)


class StatusRecorder(Notifier):
    """A notifier with no service manager that keeps every STATUS text."""

    def __init__(self) -> None:
        super().__init__({})
        self.texts: list[str] = []

    def status(self, text: str) -> bool:
        self.texts.append(text)
        return True


class Rig:
    def __init__(self, yaml: str = "", *, bias_m: float = 0.0, fusion: bool = True,
                 base: Any = None, script: Callable[..., GeometricFix] | None = None,
                 sinks: list[Any] | None = None, stamp_source: str = "sim",
                 **facts: Any) -> None:
        self.clock = VirtualClock(T0)
        self.cfg = loads_config(
            "runtime:\n  pose_guard: {mode: off}\n  status_interval_s: 0.5\n"
            f"  fusion: {{enabled: {str(fusion).lower()}, odom_rate_hz: 50}}\n" + yaml,
            "test.yaml")
        self.cam = NumberedCamera(self.clock, FPS, stamp_source=stamp_source)
        self.base = base or LineBase(SPEED, self.clock)
        backend = SeqTruthBackend(self.cam, self.base, bias_m)
        self.model = RuntimeModel(backend, value_facts(**facts))
        self.loc = ScriptedLocalizer(script or exact(self.cam, self.base))
        self.poses: list[PoseEstimate] = []
        notifier = StatusRecorder()
        self.status = notifier.texts
        self.rt = Runtime(self.cfg, self.clock, self.model, self.cam, sinks or [],
                          base=self.base if fusion else None, fusion=fusion,
                          localizer=self.loc, notifier=notifier, on_pose=self.poses.append)

    def run(self, seconds: float) -> Any:
        return self.rt.run(seconds)

    def of(self, source: str) -> list[PoseEstimate]:
        return [p for p in self.poses if p.source == source]


def test_the_localizer_takes_the_newest_frame_and_drops_the_rest() -> None:
    """30 fps frames, 100 ms per localization: about 10 localizations a second, each on the
    newest frame when it started; the two frames in between are dropped (counted), never
    queued, while the CNN keeps up with every frame."""
    rig = Rig()
    s = rig.run(2.0)
    # frame k is captured 1 ms + k/30 s after the start, so frame 3j at 1 + 100j ms; the CNN
    # takes every one (frames 0-60 in the 2 s from the first take at 2 ms)
    assert s.poses == 61 and s.dropped_stale == 0
    # the localizer first looks at 5 ms (its 5 ms poll) and each fix takes 100 ms: it starts
    # at 5, 105 ... 1905 ms on the newest frame then, 0, 3 ... 57; the two frames offered
    # while it works are replaced in its mailbox (40 skipped)
    assert [c[0] for c in rig.loc.calls] == list(range(0, 60, 3))
    assert s.geometric_attempts == 20 and s.geometric_skipped == 40
    assert s.geometric_rate_hz == pytest.approx(s.geometric_attempts / s.seconds) == 10.0
    geo = rig.of("geometric")
    assert len(geo) == s.geometric == s.geometric_attempts
    for p in geo:
        assert p.fix_source == "geometric" and p.compute_ns == 100_000_000
        # charged compute: published at 105 + 100j ms, 104 ms after the capture
        assert p.latency_ns == 104_000_000
    # STATUS every 0.5 s (502 ... 2002 ms): 15 CNN poses a window, taken 1/3, 1 and 5/3 ms
    # after capture in turn; fixes done by 502 ms: 105 ... 405 (4), then 5 a window
    line = ("30.0 fps, latency 1.0 ms (p95 1.7), 0 stale dropped, model -, fusion on, "
            "0 fixes rejected, geometric {}/s ({} fused)")
    assert rig.status == [line.format("8.0", 4)] + [line.format("10.0", 5)] * 3
    assert s.geometric_compute_ms_mean == pytest.approx(100.0)
    assert all(p.source == "cnn" and p.fix_source == "cnn" for p in rig.of("cnn"))


def test_priors_are_the_fused_estimate_at_the_frame_capture_time() -> None:
    rig = Rig(bias_m=0.05)
    rig.run(1.5)
    with_prior = [(seq, pr, cov) for seq, pr, cov in rig.loc.calls if pr is not None]
    assert len(with_prior) >= len(rig.loc.calls) - 1  # only the very first may lack one
    t0 = rig.base.t0
    assert t0 is not None
    for seq, pr, cov in with_prior[2:]:
        assert pr is not None and cov is not None and cov.shape == (3, 3)
        # the prior is for the frame's capture time, not for now (the robot moves 5 cm
        # per 100 ms): it sits on the truth of that time up to the CNN/geometric blend
        assert pr.x == pytest.approx(truth_x(rig.cam.t_of(seq), t0), abs=0.02)
        assert pr.y == pytest.approx(OFFSET[1], abs=1e-3)


def test_fused_output_rests_on_the_geometric_fixes_and_says_so() -> None:
    """A CNN biased by 0.2 m and exact geometric fixes with a 1 mm sigma: the fused output
    follows the geometry (cov floor 5 mm), and each fused pose names the path it rests on."""
    rig = Rig(bias_m=0.2)
    s = rig.run(3.0)
    fused = rig.of("fused")
    # odometry at 50 Hz from the start, fused from the first fix (2 ms): 20 ... 3000 ms
    assert s.fused == len(fused) == 150
    t0 = rig.base.t0
    assert t0 is not None
    first_geo = min(p.t_ns for p in rig.of("geometric"))
    late = [p for p in fused if p.t_ns > first_geo + 300_000_000]
    err = [abs(p.x - truth_x(p.t_ns, t0)) for p in late]
    assert max(err) < 0.02 and float(np.mean(err)) < 0.01
    assert {p.fix_source for p in late} <= {"geometric", "cnn"}
    assert any(p.fix_source == "geometric" for p in late)
    assert s.geometric_fused == s.geometric_attempts == 30  # started at 5, 105 ... 2905 ms
    # the floor: each sigma at least localizer.min_sigma_xy_m (default 5 mm)
    geo = rig.of("geometric")[0]
    assert geo.covariance[0] == pytest.approx(0.005 ** 2)


def test_rejections_and_stale_fixes_are_counted_by_reason_in_summary_and_status() -> None:
    """Script: call 0 accepted (starts the filter), then cycling too_few_inliers,
    far_from_prior, a 1.5 s late fix (stale, max_fix_age_s 1.0), a fix 3 m off (the EKF gate)
    and an accepted one."""
    reasons = ["too_few_inliers", "far_from_prior", "late", "off", "ok"]
    cam_base: dict[str, Any] = {}

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        good = exact(cam_base["cam"], cam_base["base"])(i, seq, prior)
        kind = "ok" if i == 0 else reasons[(i - 1) % len(reasons)]
        if kind == "late":
            return GeometricFix(True, None, good.pose, good.cov, compute_ms=1500.0)
        if kind == "off":
            assert good.pose is not None
            return GeometricFix(True, None, Pose2D(good.pose.x + 3.0, good.pose.y, 0.0),
                                good.cov, compute_ms=100.0)
        if kind == "ok":
            return good
        return reject(kind)
    rig = Rig(script=script)
    cam_base.update(cam=rig.cam, base=rig.base)
    s = rig.run(4.0)
    n = len(rig.loc.calls)
    expected: dict[str, int] = {}
    for i in range(1, n):
        k = reasons[(i - 1) % len(reasons)]
        name = {"late": "stale_age", "off": "gate"}.get(k, k)
        if k != "ok":
            expected[name] = expected.get(name, 0) + 1
    # the call in flight when the run ends is finished and counted
    assert s.geometric_rejected == expected
    assert s.geometric_fused == 1 + sum(
        1 for i in range(1, s.geometric_attempts) if reasons[(i - 1) % 5] == "ok")
    assert "geometric" in s.line() and "too_few_inliers" in s.line()
    assert any("rejected" in t and "far_from_prior" in t for t in rig.status)
    # a gate-rejected fix stays out of the estimate
    fused = rig.of("fused")
    t0 = rig.base.t0
    assert t0 is not None
    assert max(abs(p.x - truth_x(p.t_ns, t0)) for p in fused[40:]) < 0.05


def test_rejected_fixes_are_never_published_as_poses() -> None:
    rig = Rig(script=lambda i, seq, prior: reject("ambiguous"))
    s = rig.run(1.0)
    assert rig.of("geometric") == [] and s.geometric == 0
    assert s.geometric_rejected == {"ambiguous": s.geometric_attempts}
    assert all(p.fix_source == "cnn" for p in rig.of("fused"))


def test_without_fusion_geometric_fixes_are_published_raw_without_a_prior() -> None:
    rig = Rig(fusion=False)
    s = rig.run(1.0)
    # started at 5, 105 ... 905 ms (each 100 ms)
    assert s.geometric == s.geometric_attempts == 10 == len(rig.of("geometric"))
    assert all(pr is None for _, pr, _ in rig.loc.calls)
    assert rig.of("fused") == []


def test_non_finite_fixes_are_refused_by_reason() -> None:
    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        if i % 2:
            return GeometricFix(True, None, Pose2D(math.nan, 0.0, 0.0), np.eye(3) * 1e-6,
                                compute_ms=100.0)
        return GeometricFix(True, None, Pose2D(4.0, 1.0, 0.0), np.full((3, 3), math.inf),
                            compute_ms=100.0)
    rig = Rig(script=script)
    s = rig.run(1.0)
    assert set(s.geometric_rejected) == {"non_finite"}
    assert s.geometric_rejected["non_finite"] == s.geometric_attempts
    assert rig.of("geometric") == []


class NanBase(LineBase):
    """Odometry that reads NaN between 0.4 s and 0.5 s."""

    def read(self) -> BaseSample:
        s = super().read()
        assert self.t0 is not None
        if 0.4e9 <= s.t_ns - self.t0 < 0.5e9:
            od = Odometry(s.t_ns, s.clock, math.nan, math.nan, math.nan)
            return BaseSample(WheelState(s.t_ns, s.clock, (0,) * 4, (0.0,) * 4, (0.0,) * 4), od)
        return s


def test_nan_odometry_is_refused_and_the_jsonl_output_stays_json(tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    sink = JsonLinesSink(JsonLinesSink.Config(path=str(out)))
    base = NanBase(SPEED, None)
    rig = Rig(base=base, sinks=[sink])
    base.clock = rig.clock
    s = rig.run(1.5)
    assert s.odometry_rejected == {"non_finite": 5}  # 0.1 s at 50 Hz
    rows = [json.loads(line) for line in out.read_text().splitlines()]  # strict JSON
    fused = [r for r in rows if r["source"] == "fused"]
    # 20 ... 1500 ms at 50 Hz; a refused sample publishes the estimate at the last good one
    assert len(fused) == s.fused == 75 and all(math.isfinite(r["x"]) for r in fused)
    t0 = base.t0
    assert t0 is not None
    after = [r for r in fused if r["t_ns"] > t0 + 700_000_000]
    assert after and max(abs(r["x"] - truth_x(r["t_ns"], t0)) for r in after) < 0.02
    assert sink.refused == 0 and s.filter_resets == 0


def test_fused_poses_say_odometry_when_the_newest_fix_is_old() -> None:
    """After 1 s every path goes quiet (CNN NaN -> refused, localizer rejects): the fused
    pose is dead reckoning, and says so once the newest fix is older than
    fusion.odometry_only_after_s (0.3 s here)."""
    class QuietBackend(SeqTruthBackend):
        def infer(self, x: np.ndarray) -> np.ndarray:
            out = super().infer(x)
            if self.cam.clock.now_ns() - self.cam.t0 > 1e9:
                out[:] = math.nan
            return out

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        return reject("too_few_matches")
    rig = Rig("", script=script)
    rig.cfg = loads_config(
        "runtime:\n  pose_guard: {mode: off}\n"
        "  fusion: {enabled: true, odom_rate_hz: 50, odometry_only_after_s: 0.3}\n", "t.yaml")
    rig.rt = Runtime(rig.cfg, rig.clock, RuntimeModel(QuietBackend(rig.cam, rig.base),
                                                      value_facts()),
                     rig.cam, [], base=rig.base, fusion=True, localizer=rig.loc,
                     notifier=Notifier({}), on_pose=rig.poses.append)
    s = rig.run(2.0)
    fused = rig.of("fused")
    t_cam0 = rig.cam.t0
    assert {p.fix_source for p in fused if p.t_ns < t_cam0 + 0.9e9} == {"cnn"}
    assert {p.fix_source for p in fused if p.t_ns > t_cam0 + 1.4e9} == {"odometry"}
    # frame 30 (captured at 1001 ms) and later: 31 of the 61 frames in 2 s
    assert s.cnn_rejected == {"non_finite": 31} and s.poses == 30
    assert all(math.isfinite(p.x) for p in rig.poses)  # the NaN CNN output is not published
    assert all(p.t_ns < t_cam0 + 1.05e9 for p in rig.of("cnn"))


def test_a_map_for_another_frame_size_is_refused() -> None:
    from youbotloc.errors import ModelError
    rig = Rig()
    rig.loc.image_size = (672, 376)
    with pytest.raises(ModelError, match="map was built from 672x376"):
        rig.run(0.5)


def test_camera_frame_map_fixes_are_moved_to_the_base() -> None:
    """A map in camera label frame: the fix is the camera's planar pose; the runtime moves it
    to base_link with the offset and gives the localizer a camera prior."""
    from youbotloc.config.arm import DEFAULT_POSES
    from youbotloc.geometry import compose
    from youbotloc.youbot.kinematics import camera_in_base, camera_pose_2d, mount_transform
    t_bc = camera_in_base(DEFAULT_POSES["viewing"], mount_transform((0, 0, 0.1), (0, 0, 0)))
    off = camera_pose_2d(t_bc)
    holder: dict[str, Any] = {}

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        base_fix = exact(holder["cam"], holder["base"])(i, seq, prior)
        assert base_fix.pose is not None
        return GeometricFix(True, None, compose(base_fix.pose, off), base_fix.cov,
                            compute_ms=100.0)
    rig = Rig(script=script, camera_in_base=tuple(t_bc.ravel()))
    holder.update(cam=rig.cam, base=rig.base)
    rig.loc.label_frame = "camera"
    rig.rt = Runtime(rig.cfg, rig.clock, rig.model, rig.cam, [], base=rig.base, fusion=True,
                     localizer=rig.loc, notifier=Notifier({}), on_pose=rig.poses.append)
    rig.run(1.0)
    t0 = rig.base.t0
    assert t0 is not None
    geo = rig.of("geometric")
    assert geo and all(abs(p.x - truth_x(p.t_ns, t0)) < 1e-6 for p in geo)
    seq, prior, _ = rig.loc.calls[-1]
    assert prior is not None
    want = compose(Pose2D(truth_x(rig.cam.t_of(seq), t0), OFFSET[1], 0.0), off)
    assert prior.x == pytest.approx(want.x, abs=0.01)


# -- the camera offset of real frames -------------------------------------------------------
def camera_model_rig(yaml: str = "", stamp_source: str = "file") -> Rig:
    from youbotloc.config.arm import DEFAULT_POSES
    from youbotloc.youbot.kinematics import camera_in_base, mount_transform
    t_bc = camera_in_base(DEFAULT_POSES["viewing"], mount_transform((0, 0, 0.1), (0, 0, 0)))
    return Rig(yaml, fusion=False, script=lambda i, s, p: reject("no_candidates"),
               stamp_source=stamp_source, label_frame="camera",
               camera_in_base=tuple(t_bc.ravel()))


def test_replayed_frames_with_a_simulated_arm_offset_warn_once(
        caplog: pytest.LogCaptureFixture) -> None:
    rig = camera_model_rig()
    with caplog.at_level(logging.WARNING):
        rig.run(0.5)
    warns = [r for r in caplog.records if "not the simulator's" in r.message]
    assert len(warns) == 1
    assert "camera_offset" in warns[0].message and "T_base_cam" in warns[0].message


@pytest.mark.parametrize("how", ["model", "config", "none"])
def test_an_explicit_camera_offset_is_used_without_a_warning(
        how: str, caplog: pytest.LogCaptureFixture) -> None:
    rig = camera_model_rig(f"  camera_offset: {how}\n")
    with caplog.at_level(logging.WARNING):
        rig.run(0.3)
    assert not [r for r in caplog.records if "not the simulator's" in r.message]
    p = rig.of("cnn")[0]
    cam_x = truth_x(rig.cam.t_of(p.frame_seq), rig.base.t0 or rig.cam.t0)
    if how == "none":
        assert p.x == pytest.approx(cam_x, abs=1e-4)  # the camera pose as the model says
    else:
        assert p.x < cam_x - 0.1  # moved back to base_link, behind the camera


def test_simulated_frames_do_not_warn(caplog: pytest.LogCaptureFixture) -> None:
    rig = camera_model_rig(stamp_source="sim")
    with caplog.at_level(logging.WARNING):
        rig.run(0.3)
    assert not [r for r in caplog.records if "not the simulator's" in r.message]


@pytest.mark.parametrize("policy", ["geometric", "fused", "none"])
def test_the_prior_policy(policy: str) -> None:
    """``geometric`` (default): a prior only while the filter rests on a geometric fix at
    most prior_max_age_s (0.5 s) old; ``fused``: whenever the filter runs (CNN-only too);
    ``none``: never. The script accepts calls 0-2 and rejects the rest."""
    holder: dict[str, Any] = {}

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        if i < 3:
            return exact(holder["cam"], holder["base"])(i, seq, prior)
        return reject("too_few_inliers")
    rig = Rig(f"  localizer: {{prior: {policy}, prior_max_age_s: 0.5}}\n", script=script)
    holder.update(cam=rig.cam, base=rig.base)
    rig.run(2.0)
    calls = rig.loc.calls
    t_last_ok = rig.cam.t_of(calls[2][0])
    has = [pr is not None for _, pr, _ in calls]
    if policy == "none":
        assert not any(has)
    elif policy == "fused":
        assert all(has[1:])  # the CNN started the filter before the second call
    else:
        assert not has[0] and all(has[1:3])
        for (seq, _pr, _), h in zip(calls[3:], has[3:]):
            assert h == (rig.cam.t_of(seq) - t_last_ok <= 500_000_000)
        assert not has[-1]


def test_a_localizer_that_raises_on_a_frame_is_counted_not_fatal(
        caplog: pytest.LogCaptureFixture) -> None:
    holder: dict[str, Any] = {}

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        if i % 3 == 1:
            raise RuntimeError("cv2.error: bad frame")
        return exact(holder["cam"], holder["base"])(i, seq, prior)
    rig = Rig(script=script)
    holder.update(cam=rig.cam, base=rig.base)
    with caplog.at_level(logging.WARNING):
        s = rig.run(1.5)
    n = s.geometric_attempts
    assert s.geometric_rejected["localizer_error"] == len(range(1, n, 3))
    assert s.geometric == n - s.geometric_rejected["localizer_error"]
    assert s.stop_reason == "time"
    assert "localizer failed on frame" in caplog.text


def test_the_localizer_thread_on_a_real_clock_takes_frames_and_stops_cleanly() -> None:
    """The same thread on the monotonic clock (no timing asserted): it takes frames from the
    mailbox, publishes its fixes with their frame numbers, and ends with the run."""
    from tests.infer.conftest import NumberedCamera, frame_value, value_model
    from youbotloc.clock import MonotonicClock

    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        return GeometricFix(True, None, Pose2D(float(seq), 0.0, 0.0), np.eye(3) * 1e-4)
    loc = ScriptedLocalizer(script)
    cfg = loads_config("runtime: {pose_guard: {mode: off}, fusion: {enabled: false}}\n", "t")
    poses: list[PoseEstimate] = []
    clock = MonotonicClock()
    cam = NumberedCamera(clock, fps=50)
    rt = Runtime(cfg, clock, value_model(), cam, [], localizer=loc,
                 notifier=Notifier({}), on_pose=poses.append)
    s = rt.run(seconds=0.4)
    geo = [p for p in poses if p.source == "geometric"]
    assert geo and len(geo) == s.geometric == len(loc.calls)
    for p in geo:  # the fix is of the frame it was computed on
        assert p.x == p.frame_seq and frame_value(p.frame_seq) > 0 and p.compute_ns > 0
    assert cam.closed == 1


def test_without_fusion_a_fix_with_a_broken_covariance_is_not_published() -> None:
    def script(i: int, seq: int, prior: Pose2D | None) -> GeometricFix:
        return GeometricFix(True, None, Pose2D(4.0, 1.0, 0.0), np.full((3, 3), math.inf),
                            compute_ms=100.0)
    rig = Rig(fusion=False, script=script)
    s = rig.run(1.0)
    assert rig.of("geometric") == [] and s.geometric == 0
    assert s.geometric_rejected == {"non_finite": s.geometric_attempts}


def test_replayed_recorded_stamps_are_not_stale() -> None:
    """A replay with timestamps: source carries capture times from long ago: a fix's age
    counts from the frame's receipt, as the latency does."""
    rig = Rig(fusion=False, script=lambda i, seq, p: GeometricFix(
        True, None, Pose2D(1.0, 1.0, 0.0), np.eye(3) * 1e-4, compute_ms=100.0))
    rig.cam = NumberedCamera(rig.clock, FPS, stamp=lambda seq, t: 5_000 + seq)
    rig.rt = Runtime(rig.cfg, rig.clock, rig.model, rig.cam, [], localizer=rig.loc,
                     notifier=Notifier({}), on_pose=rig.poses.append)
    s = rig.run(1.0)
    assert s.geometric == 10 and "stale_age" not in s.geometric_rejected
    assert all(p.t_ns == 5_000 + p.frame_seq for p in rig.of("geometric"))
