"""ThreadedCamera: the newest-frame slot, timeouts, reconnect with backoff, gaps and events,
close. Run through the V4L2 backend on the fake V4L2 device, in virtual time.
"""

from __future__ import annotations

import pytest

from tests.drivers.camera.v4l2world import PERIOD_30, make, take
from tests.fakes.cv2_capture import (
    VGA,
)
from youbotloc.errors import (
    DeviceIOError,
)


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
