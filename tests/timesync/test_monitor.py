"""SyncMonitor in virtual time: periodic bursts, callbacks, live model, stop."""

from __future__ import annotations

import threading

import pytest

from tests.timesync.ntpfake import Step, make
from youbotloc.clock import MonotonicClock
from youbotloc.timesync.client import Measurement, SntpClient
from youbotloc.timesync.monitor import SyncMonitor

pytestmark = pytest.mark.timeout(30)


def test_monitor_measures_periodically_in_virtual_time() -> None:
    host, remote, tr = make(offset_ns=800_000_000, drift_ppm=30.0)
    got: list[Measurement] = []
    enough = threading.Event()

    def on_m(m: Measurement) -> None:
        got.append(m)
        if len(got) >= 20:
            enough.set()

    client = SntpClient(tr, host, host)
    mon = SyncMonitor(client, host, interval_s=2.0, burst=3, on_measurement=on_m)
    with mon:
        assert enough.wait(10.0)
    # each burst is 3 exchanges; bursts start 2 s apart in virtual time
    starts = [m.t1_unix_ns for m in got[:20]]
    gaps = {b - a for a, b in zip(starts, starts[1:])}
    assert all(abs(g - 2_000_000_000) < 2_000_000 for g in gaps)
    model = mon.model
    assert model is not None and model.n_used >= 20
    assert model.drift_ppm == pytest.approx(30.0, abs=0.5)
    t_r = remote.now_ns()
    assert abs(model.to_local(t_r) - remote.to_base(t_r)) < 20_000


def test_monitor_counts_failures_and_recovers() -> None:
    host, _, tr = make()
    tr.queue([Step(action="drop")] * 2)
    errors: list[Exception] = []
    mon = SyncMonitor(SntpClient(tr, host, host), host, interval_s=1.0, burst=2,
                      on_error=errors.append)
    assert mon.measure_once() is None
    assert mon.errors == 1 and len(errors) == 1 and mon.model is None
    assert mon.measure_once() is not None and mon.model is not None


def test_monitor_stops_on_kiss_of_death() -> None:
    host, _, tr = make()
    tr.queue([Step(), Step(action="kod")])
    errors: list[Exception] = []
    mon = SyncMonitor(SntpClient(tr, host, host), host, interval_s=1.0, burst=1,
                      on_error=errors.append).start()
    assert mon.wait_first(5.0)
    assert mon._thread is not None
    mon._thread.join(5.0)
    assert not mon._thread.is_alive()  # the thread ended by itself at the kiss-o'-death
    mon.stop()
    assert mon.kiss_of_death == "RATE" and "RATE" in str(mon.last_error)
    assert tr.calls == 2 and len(mon.measurements) == 1 and mon.errors == 0
    assert [type(e).__name__ for e in errors] == ["KissOfDeathError"]
    assert mon.measure_once() is None and tr.calls == 2  # nothing sent ever after


def test_monitor_fits_the_last_n_and_keeps_all() -> None:
    host, _, tr = make(offset_ns=5_000_000)
    mon = SyncMonitor(SntpClient(tr, host, host), host, interval_s=1.0, burst=1,
                      max_kept=None, fit_last=3)
    for _ in range(5):
        assert mon.measure_once() is not None
    model = mon.model
    assert model is not None and model.n_used == 3 and len(mon.measurements) == 5
    assert abs(model.to_local(host.now_ns() + 5_000_000) - host.now_ns()) < 200_000


def test_monitor_real_clock_stops_promptly() -> None:
    host, _, tr = make()
    mon = SyncMonitor(SntpClient(tr, host, host), MonotonicClock(), interval_s=60.0, burst=1)
    mon.start()
    assert mon.wait_first(5.0)
    t0 = MonotonicClock().now_ns()
    mon.stop()
    assert MonotonicClock().now_ns() - t0 < 2_000_000_000
    with pytest.raises(ValueError):
        SyncMonitor(SntpClient(tr, host, host), host, interval_s=0.0)
