"""The ``sim`` camera plugin (a ThreadedCamera): its capture thread in virtual and real time."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tests.sim.simctx import SMALL_CAM, make, vclock
from youbotloc import registry
from youbotloc.clock import NS_PER_S, Rate, s_to_ns
from youbotloc.config import PluginSpec, loads_config
from youbotloc.errors import DeviceIOError
from youbotloc.registry import DeviceContext
from youbotloc.sim.camera import SimCamera
from youbotloc.sim.world import SIM_EPOCH_NS


def collect(ctx: DeviceContext, cam: SimCamera, seconds: float) -> list:
    frames = []
    seq = -1
    end = ctx.clock.now_ns() + s_to_ns(seconds)
    with vclock(ctx).participant():
        cam.open()
        try:
            while ctx.clock.now_ns() < end:
                f = cam.latest(0.5, newer_than=seq)
                if f is not None:
                    frames.append(f)
                    seq = f.seq
        finally:
            cam.close()
    return frames


def test_camera_in_virtual_time_delivers_the_configured_fps_with_jitter() -> None:
    ctx = make(frame_jitter_ms=2.0)
    cam = registry.create("camera", PluginSpec("sim", {"fps": 20, **SMALL_CAM}), ctx)
    frames = collect(ctx, cam, 5.0)
    assert len(frames) == pytest.approx(100, abs=2)
    assert [f.seq for f in frames] == list(range(len(frames)))
    t = np.array([f.t_ns for f in frames], dtype=np.int64)
    dt = np.diff(t) / 1e6
    assert np.mean(dt) == pytest.approx(50.0, abs=0.5)
    assert 1.5 < np.std(dt) < 4.5  # two frames' jitter of 2 ms each: about 2.8 ms
    assert all(f.clock == ctx.clock.name and f.stamp_source == "sim" for f in frames)
    assert frames[0].image.shape == (94, 168, 3) and frames[0].image.dtype == np.uint8
    assert cam.stats.new == len(frames) and cam.stats.dropped == 0
    # the consumer sleeps to each announced capture time, so it takes every frame at once
    assert all(f.meta["age_ns"] == 0 for f in frames)


def test_camera_drops_are_counted() -> None:
    ctx = make(frame_drop_prob=0.2)
    cam = registry.create("camera", PluginSpec("sim", {"fps": 30, **SMALL_CAM}), ctx)
    frames = collect(ctx, cam, 6.0)
    dropped = sum(f.dropped_before for f in frames)
    assert 0.1 < dropped / (dropped + len(frames)) < 0.3
    assert cam.stats.dropped >= dropped  # plus any dropped after the last delivered frame
    assert cam.stats.dropped - dropped < 10


def test_camera_frames_follow_the_robot_and_the_arm() -> None:
    ctx = make()
    arm = registry.create("arm", ctx.config.arm, ctx)
    cam = registry.create("camera", PluginSpec("sim", {"fps": 10, **SMALL_CAM}), ctx)
    frames = collect(ctx, cam, 3.0)
    assert np.mean(np.abs(frames[0].image.astype(int) - frames[-1].image)) > 3
    q = list(ctx.config.arm_poses["viewing"])
    q[0] += 0.6
    arm.command_positions(q)
    moved = collect(ctx, cam, 2.0)
    a, b = cam.render_at(frames[-1].t_ns, 1)[0], moved[-1].image
    assert np.mean(np.abs(a.astype(int) - b)) > 10
    assert moved[-1].meta["sim_base_pose"][0] > frames[0].meta["sim_base_pose"][0]


def test_stereo_frames_and_scale() -> None:
    ctx = make()
    cam = registry.create("camera", PluginSpec("sim", {"stereo": True, "scale": 0.5}), ctx)
    assert (cam.intrinsics.width, cam.intrinsics.height) == (336, 188)
    f = collect(ctx, cam, 0.1)[-1]
    assert f.right is not None and f.right.shape == f.image.shape == (188, 336, 3)
    assert np.mean(np.abs(f.image.astype(int) - f.right)) > 2  # 12 cm apart: not the same


def test_camera_render_is_deterministic_for_time_and_seed() -> None:
    a = registry.create("camera", PluginSpec("sim", SMALL_CAM), make())
    b = registry.create("camera", PluginSpec("sim", SMALL_CAM), make())
    t = SIM_EPOCH_NS + 7 * NS_PER_S
    np.testing.assert_array_equal(a.render_at(t, 3)[0], b.render_at(t, 3)[0])


def test_several_participant_threads_share_virtual_time() -> None:
    ctx = make()
    cam = registry.create("camera", PluginSpec("sim", {"fps": 25, **SMALL_CAM}), ctx)
    base = registry.create("base", ctx.config.base, ctx)
    base_times: list[int] = []
    frames: list = []
    stop_at = ctx.clock.now_ns() + s_to_ns(4.0)
    start = threading.Barrier(3)  # time cannot pass before every participant has joined

    def base_loop() -> None:
        with vclock(ctx).participant():
            start.wait()
            rate = Rate(ctx.clock, 100.0)
            while ctx.clock.now_ns() < stop_at:
                base_times.append(base.read().ground_truth_t_ns)
                rate.sleep()

    def cam_loop() -> None:
        with vclock(ctx).participant():
            start.wait()
            seq = -1
            while ctx.clock.now_ns() < stop_at:
                f = cam.latest(0.2, newer_than=seq)
                if f is not None:
                    frames.append(f)
                    seq = f.seq

    with vclock(ctx).participant():
        cam.open()
        threads = [threading.Thread(target=base_loop), threading.Thread(target=cam_loop)]
        for th in threads:
            th.start()
        start.wait()
        while any(th.is_alive() for th in threads):
            ctx.clock.sleep(0.1)
        cam.close()
    assert len(base_times) == pytest.approx(400, abs=3)
    assert np.all(np.diff(base_times) == s_to_ns(0.01))
    assert len(frames) == pytest.approx(100, abs=2)


def test_latest_times_out_and_refuses_when_closed() -> None:
    ctx = make()
    cam = registry.create("camera", PluginSpec("sim", {"fps": 2, **SMALL_CAM}), ctx)
    with pytest.raises(DeviceIOError, match="not open"):
        cam.latest(0.1)
    with vclock(ctx).participant():
        cam.open()
        t0 = ctx.clock.now_ns()
        assert cam.latest(0.1) is None  # next frame is 0.5 s away
        assert ctx.clock.now_ns() - t0 == s_to_ns(0.1)
        f = cam.latest(1.0)
        assert f is not None and f.seq == 0
        again = cam.latest(0.0)  # newer_than=-1 returns the newest again...
        assert again is not None and again.seq == f.seq and again.image is f.image
        # ...which is not a duplicate: that counts frames the device itself repeated
        assert cam.stats.duplicate == 0 and cam.stats.new == 1
        cam.close()
    cam.close()  # idempotent


def test_realtime_camera_runs_on_the_monotonic_clock() -> None:
    from youbotloc.clock import MonotonicClock
    cfg = loads_config("sim: {realtime: true}\n")
    ctx = DeviceContext(cfg, MonotonicClock())
    cam = registry.create("camera", PluginSpec("sim", {"fps": 40, **SMALL_CAM}), ctx)
    with cam:
        f1 = cam.latest(1.0)
        f2 = cam.latest(1.0, newer_than=f1.seq)
    assert f1 is not None and f2 is not None
    assert 10e6 < f2.t_ns - f1.t_ns < 80e6


def test_no_frames_are_lost_when_the_opener_sleeps_right_away() -> None:
    ctx = make()
    cam = registry.create("camera", PluginSpec("sim", {"fps": 30, **SMALL_CAM}), ctx)
    with vclock(ctx).participant():
        cam.open()
        ctx.clock.sleep(1.0)  # the capture thread already takes part: time waits for it
        f = cam.latest(0.0)
        cam.close()
    assert cam.stats.dropped == 0
    assert f is not None and f.seq == cam.stats.new - 1 and cam.stats.new in (29, 30)
