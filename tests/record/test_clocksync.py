"""The recorder's clock link against a fake NTP server that speaks the protocol."""

from __future__ import annotations

from tests.timesync.ntpfake import Step, make
from youbotloc.record.clocksync import ClockLink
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
    for _ in range(3):
        link.measure_once()
    assert tr.calls == 3 and link.failures == 2 and len(link.measurements) == 1
