"""The recorder's clock link (an adapter over timesync's SyncMonitor) against a fake NTP server
that speaks the protocol: on its own, and through the recorder (the production path)."""

from __future__ import annotations

import json
from pathlib import Path

from tests.fakes.record_world import FakeArm, FakeBase, FakeCamera, FakeWorld, recorder_config
from tests.timesync.ntpfake import FakeNtpTransport, Step, make
from youbotloc.config import loads_config
from youbotloc.record import session as fmt
from youbotloc.record.clocksync import ClockLink
from youbotloc.record.recorder import Devices, record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext
from youbotloc.timesync.client import SntpClient


def test_kiss_of_death_stops_the_measurements_and_keeps_what_was_measured() -> None:
    host, _, tr = make(offset_ns=3_000_000)
    tr.queue([Step(), Step(action="kod"), Step(), Step()])
    link = ClockLink(SntpClient(tr, host, host), host, interval_s=1.0, burst=1)
    events: list[tuple[str, str]] = []
    link.attach(None, lambda kind, msg, **kw: events.append((kind, msg)))
    for _ in range(4):
        link.measure_once()
    assert tr.calls == 2  # nothing sent to the server after its kiss-o'-death
    assert link.kiss_of_death == "RATE"
    assert len(link.measurements) == 1 and link.offset_ms == 3.0
    assert [k for k, _ in events] == ["timesync"] and "kiss-o'-death" in events[0][1]
    assert link.failures == 0


def test_ordinary_failures_keep_polling() -> None:
    host, _, tr = make()
    tr.queue([Step(action="drop"), Step(action="garbage"), Step()])
    link = ClockLink(SntpClient(tr, host, host), host, interval_s=1.0, burst=1)
    events: list[str] = []
    link.attach(None, lambda kind, msg, **kw: events.append(msg))
    for _ in range(3):
        link.measure_once()
    assert tr.calls == 3 and link.failures == 2 and len(link.measurements) == 1
    assert events == [events[0]] and "failed (1x)" in events[0]  # noted at the 1st, 5th...


def test_no_remote_clock_is_the_identity() -> None:
    host, _, _ = make()
    link = ClockLink(None, host)
    link.start()
    link.stop()
    assert link.identity and link.offset_ms == 0.0 and link.to_local(123) == 123
    assert link.measurements == [] and link.kiss_of_death is None


def _record_with_ntp(tmp_path: Path, script: list[Step], duration_s: float = 10.0
                     ) -> tuple[FakeWorld, FakeNtpTransport, ClockLink, Session]:
    """A recording whose clock link is the real SntpClient on the fake NTP server, measuring
    the fake world's remote clock (the youBot PC)."""
    w = FakeWorld()
    tr = FakeNtpTransport(w.clock, w.remote)
    tr.queue(script)
    link = ClockLink(SntpClient(tr, w.clock, w.clock), w.clock, interval_s=2.0, burst=1)
    cfg = recorder_config()
    out = record_session(cfg, DeviceContext(cfg, w.clock), tmp_path / "s",
                         duration_s, devices=Devices(FakeBase(w), FakeArm(w), FakeCamera(w)),
                         clock_link=link)
    return w, tr, link, Session.open(out)


def test_recording_measures_every_interval_and_corrects_remote_stamps(tmp_path: Path) -> None:
    w, tr, link, s = _record_with_ntp(tmp_path, [])
    # one burst before the threads, one per 2 s from the start (0, 2, 4, 6, 8; the one due
    # at 10 s may or may not beat the stop), one after they stop
    lines = (s.path / fmt.CLOCK_FILE).read_text().splitlines()
    assert 7 <= len(lines) <= 8 and tr.calls == len(lines)
    assert link.kiss_of_death is None and link.failures == 0
    # the fake's offset is the remote clock's 0.35 s plus the exchange's own delays (0.1 ms)
    offset_ms = link.offset_ms
    assert offset_ms is not None and abs(offset_ms - 350.0) < 1.0
    t_remote, t_local = s.base["t_ns"], s.base["t_local_ns"]
    host = [w.remote.to_base(int(t)) for t in t_remote]
    assert max(abs(int(a) - b) for a, b in zip(t_local, host)) < 200_000  # within 0.2 ms


def test_kiss_of_death_during_a_recording_stops_measuring_and_the_recording_goes_on(
        tmp_path: Path) -> None:
    # before the threads (1), the thread's first burst (2), at 2 s (3), at 4 s the KoD (4)
    w, tr, link, s = _record_with_ntp(tmp_path, [Step(), Step(), Step(), Step(action="kod")])
    assert tr.calls == 4  # nothing was sent after the kiss-o'-death, the stop burst neither
    assert link.kiss_of_death == "RATE"
    lines = (s.path / fmt.CLOCK_FILE).read_text().splitlines()
    assert len(lines) == 3 and all(json.loads(x)["stratum"] == 8 for x in lines)
    kod = [e for e in s.events() if e["kind"] == "timesync"]
    assert len(kod) == 1 and "kiss-o'-death" in kod[0]["message"]
    assert "3 measurements" in kod[0]["message"]
    assert s.finished and s.meta["stop_reason"] == "duration"
    assert s.frames["t_ns"].size >= 290  # 10 s at 30 fps: the recording did not stop
    assert (s.base["t_local_ns"] > 0).all()  # the measurements before it still correct


def test_the_live_fit_takes_the_configured_outlier_gate() -> None:
    cfg = loads_config("timesync: {remote: '127.0.0.1:12300', outlier_sigma: 4.5}\n", "r.yaml")
    link = ClockLink.from_config(cfg, DeviceContext(cfg))
    assert link.monitor is not None and link.monitor.outlier_sigma == 4.5
