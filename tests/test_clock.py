"""Clocks: virtual time driven by tests and by sleeping participants, drifting remote clocks."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.clock import (
    HOST_MONO,
    DriftingClock,
    MonotonicClock,
    Rate,
    RealtimeClock,
    StampGaps,
    VirtualClock,
    ns_to_s,
    s_to_ns,
    utc_now_iso,
)


def test_system_clocks_are_named_and_advance() -> None:
    mono, real = MonotonicClock(), RealtimeClock()
    assert mono.name == HOST_MONO and real.name == "host_realtime"
    a = mono.now_ns()
    mono.sleep(0.002)
    assert mono.now_ns() - a >= 2_000_000
    assert real.now_ns() > 1_600_000_000 * 10**9  # epoch, not boot time


def test_virtual_clock_moves_only_when_told() -> None:
    c = VirtualClock(1000)
    assert c.now_ns() == 1000 and c.is_virtual
    c.advance(500)
    assert c.now_ns() == 1500
    c.set(2000)
    assert c.now_ns() == 2000
    with pytest.raises(ValueError):
        c.set(10)
    with pytest.raises(ValueError):
        c.advance(-1)


def test_sleep_without_participants_jumps() -> None:
    c = VirtualClock(0)
    c.sleep(2.5)
    assert c.now_ns() == 2_500_000_000


def test_participants_advance_together_in_order() -> None:
    """Two threads at 10 Hz and 3 Hz interleave by virtual time, not by wall time."""
    c = VirtualClock(0)
    events: list[tuple[int, str]] = []
    lock = threading.Lock()
    ready = threading.Barrier(2)

    def worker(name: str, period_ns: int, n: int) -> None:
        with c.participant():
            ready.wait()
            t = 0
            for _ in range(n):
                t += period_ns
                c.sleep_until_ns(t)
                with lock:
                    events.append((c.now_ns(), name))

    ts = [threading.Thread(target=worker, args=("fast", 100_000_000, 10)),
          threading.Thread(target=worker, args=("slow", 333_000_000, 3))]
    for t in ts:
        t.start()
    for t in ts:
        t.join(timeout=10)
    assert not any(t.is_alive() for t in ts)
    times = [e[0] for e in events]
    assert times == sorted(times)
    assert c.now_ns() == 1_000_000_000
    assert [e for e in events if e[1] == "slow"] == [(333_000_000, "slow"),
                                                     (666_000_000, "slow"),
                                                     (999_000_000, "slow")]


def test_release_wakes_sleepers() -> None:
    c = VirtualClock(0)
    done = threading.Event()

    def sleeper() -> None:
        with c.participant():
            # another participant that never sleeps holds time still
            c.sleep(100.0)
        done.set()

    with c.participant():
        t = threading.Thread(target=sleeper)
        t.start()
        assert not done.wait(0.2)
        c.release()
        assert done.wait(5)
    t.join()


def test_drifting_clock_offset_and_drift() -> None:
    base = VirtualClock(10**18)
    remote = DriftingClock(base, offset_ns=350_000_000, drift_ppm=20.0)
    assert remote.now_ns() - base.now_ns() == 350_000_000
    base.advance(100 * 10**9)  # 100 s later: +2 ms of drift
    assert remote.now_ns() - base.now_ns() == 352_000_000
    assert remote.to_base(remote.now_ns()) == base.now_ns()


@given(st.integers(-10**10, 10**10), st.floats(-500, 500), st.integers(0, 10**13))
def test_drifting_clock_inverse(offset: int, ppm: float, elapsed: int) -> None:
    base = VirtualClock(0)
    remote = DriftingClock(base, offset_ns=offset, drift_ppm=ppm, epoch_ns=0)
    t = elapsed
    assert abs(remote.to_base(remote.from_base(t)) - t) <= 2


def test_rate_keeps_schedule_and_counts_overruns() -> None:
    c = VirtualClock(0)
    r = Rate(c, 100.0)
    for _ in range(10):
        r.sleep()
    assert c.now_ns() == 100_000_000
    c.advance(50_000_000)  # a slow iteration
    r.sleep()
    assert r.overruns == 1


def test_unit_helpers() -> None:
    assert s_to_ns(1.5) == 1_500_000_000
    assert ns_to_s(250_000_000) == 0.25


def test_stamp_gaps_find_silences_longer_than_the_threshold() -> None:
    g = StampGaps(0.5)
    ms = 1_000_000
    got = [g.step(t * ms) for t in (0, 10, 20, 520, 530, 1031, 1031, 900, 1040)]
    # 20 -> 520 is exactly 0.5 s: not a gap; 530 -> 1031 is; a repeat or a step back is ignored
    assert got == [None, None, None, None, None, (530 * ms, 1031 * ms), None, None, None]
    assert g.count == 1 and g.longest_ns == 501 * ms
    with pytest.raises(ValueError):
        StampGaps(0.0)


def test_utc_stamps_are_iso_8601_to_the_second() -> None:
    # 2000-03-01 is day 11017 of the Unix epoch (30 years with 7 leap days, then Jan + Feb)
    assert utc_now_iso(0) == "1970-01-01T00:00:00Z"
    assert utc_now_iso((11017 * 86400 + 3723) * 10**9 + 999_999_999) == "2000-03-01T01:02:03Z"
    import re
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", utc_now_iso())
