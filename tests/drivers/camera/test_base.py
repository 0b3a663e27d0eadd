"""ThreadedCamera: the newest-frame slot, timeouts, reconnect with backoff, gaps and events,
close (through the V4L2 backend on the fake V4L2 device), and the hooks for cameras that make
frames at known times (``_pace_until``, an injected clock). All in virtual time.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.drivers.camera.v4l2world import PERIOD_30, T0, V4l2World, make, take
from tests.fakes.cv2_capture import VGA
from youbotloc.clock import VirtualClock
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.errors import DeviceIOError


def test_slow_consumer_gets_the_newest_frame_never_a_stale_one(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world) as cam:
            seq, ages = -1, []
            for _ in range(10):
                f = cam.latest(1.0, newer_than=seq)
                assert f is not None
                seq = f.seq
                ages.append(f.meta["age_ns"])
                world.clock.sleep(0.1)  # a slow model: 3 frame periods
            stats = cam.stats
    assert max(ages) < PERIOD_30 + 5_000_000  # never a frame from the V4L2 queue backlog
    assert stats.skipped >= 15  # frames replaced before anybody took them
    assert world.dev.device_dropped == 0  # the thread kept the V4L2 buffers free
    assert stats.last_age_ns == ages[-1]


def test_latest_does_not_block_and_times_out_on_the_clock(world: V4l2World) -> None:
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


def test_transient_read_failures_do_not_reconnect(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world) as cam:
            take(cam, 2)
            world.dev.fail_reads = 2
            take(cam, 2)
            stats = cam.stats
    assert stats.read_errors == 2 and stats.reconnects == 0


def test_unplug_and_replug_reconnects_with_backoff_and_shows_the_gap(world: V4l2World) -> None:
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
    assert events[2].gap_ns is not None and events[2].gap_ns > 3.4e9
    # the API the recorder consumes (events.jsonl): keep these fields
    assert events[2].to_dict() == {"t_ns": events[2].t_ns, "clock": world.clock.name,
                                   "kind": "reconnected", "detail": "after 3 attempt(s)",
                                   "gap_ns": events[2].gap_ns}
    assert events[2].t_ns - before[-1].t_ns == events[2].gap_ns


def test_without_reconnect_the_loss_reaches_the_consumer(world: V4l2World) -> None:
    with world.clock.participant():
        with make(world, reconnect=False) as cam:
            (f,) = take(cam, 1)
            world.bus.unplug(world.dev)
            with pytest.raises(DeviceIOError, match="reads failed in a row"):
                cam.latest(1.0, newer_than=f.seq)


def test_close_is_idempotent_and_stops_the_thread(world: V4l2World) -> None:
    cam = make(world)
    with world.clock.participant():
        cam.open()
        take(cam, 1)
        cam.close()
        cam.close()
    assert cam._thread is None
    assert all(c.released for c in world.bus.captures)


# --- the hooks, on a backend that makes frames at known times --------------------------------

class Ticker(ThreadedCamera):
    """Frames every ``period_ns`` from open, paced with ``_pace_until``; ``n`` of them."""

    def __init__(self, clock: VirtualClock, period_ns: int, n: int = 10**9) -> None:
        super().__init__(None, clock=clock)
        self.period_ns, self.n = period_ns, n
        self.opened = 0

    def _connect(self) -> None:
        self.opened += 1
        self.k = 0
        self.t0 = self.clock.now_ns()

    def _capture(self) -> Captured | None:
        if self.k >= self.n:
            return None
        self.k += 1
        if self._pace_until(self.t0 + self.k * self.period_ns):
            return None
        return Captured(np.full((2, 2, 3), self.k, np.uint8), self.clock.now_ns(), "sim")

    def _disconnect(self) -> None:
        pass


def test_paced_frames_reach_a_virtual_time_consumer_at_their_capture_time() -> None:
    clock = VirtualClock(T0)
    cam = Ticker(clock, 40_000_000)
    with clock.participant():
        cam.open()
        frames = take(cam, 5)
        cam.close()
    assert [f.t_ns - T0 for f in frames] == [40_000_000 * k for k in range(1, 6)]
    assert [f.meta["age_ns"] for f in frames] == [0] * 5  # woken with each frame, not polling
    assert cam.clock is clock and cam.ctx is None


def test_the_capture_thread_takes_part_before_open_returns() -> None:
    class SlowStart(Ticker):
        def _run(self) -> None:
            time.sleep(0.2)  # a busy machine: the thread gets going late
            super()._run()

    clock = VirtualClock(T0)
    cam = SlowStart(clock, 100_000_000)
    with clock.participant():
        cam.open()
        clock.sleep(1.0)  # without the thread in the clock, time would jump past every frame
        f = cam.latest(0.0)
        stats = cam.stats
        cam.close()
    assert f is not None and f.seq == 9 and f.t_ns == T0 + 1_000_000_000
    assert stats.new == 10 and stats.skipped == 9


@pytest.mark.parametrize("hold", [1, 4])
def test_a_late_consumer_takes_the_held_frames_in_order(hold: int) -> None:
    """A recorder thread that wakes 1 s late on a busy machine, with 10 frames made meanwhile:
    it gets the last ``hold`` of them oldest first, and the rest are counted as skipped."""
    clock = VirtualClock(T0)
    cam = Ticker(clock, 100_000_000)
    cam.hold(hold)
    with clock.participant():
        cam.open()
        clock.sleep(1.0)  # frames 0..9 made at 0.1 .. 1.0 s, none taken
        got, last = [], -1
        for _ in range(hold):
            f = cam.next_frame(0.0, after=last)
            assert f is not None
            got.append(f.seq)
            last = f.seq
        newest = cam.next_frame(0.0, after=last)
        stats = cam.stats
        cam.close()
    assert got == list(range(10 - hold, 10))
    assert newest is None  # each held frame once, never twice
    assert stats.new == 10 and stats.skipped == 10 - hold


def test_hold_refuses_nonsense() -> None:
    cam = Ticker(VirtualClock(T0), 100_000_000)
    for bad in (0, -1, 10001):
        with pytest.raises(ValueError, match="hold"):
            cam.hold(bad)


def test_latest_refuses_a_camera_never_opened_and_a_reopen_starts_empty() -> None:
    clock = VirtualClock(T0)
    cam = Ticker(clock, 100_000_000, n=2)
    with pytest.raises(DeviceIOError, match="Ticker: the camera is not open"):
        cam.latest(0.1)
    with clock.participant():
        cam.open()
        assert len(take(cam, 2)) == 2
        assert cam.latest(1.0, newer_than=1) is None and cam.finished
        cam.close()
        assert cam.latest(0.0) is not None  # after close the last frame is still there
        cam.open()
        t_open = clock.now_ns()
        f = cam.latest(0.0)
        assert f is None or f.t_ns > t_open  # nothing from before the reopen
        (g,) = take(cam, 1)
        cam.close()
    assert g.seq == 2 and g.t_ns == t_open + 100_000_000 and cam.opened == 2
