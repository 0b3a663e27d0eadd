"""``check``: the offset it reports is the robust fit of the whole window, not one sample."""

from __future__ import annotations

import pytest

from tests.timesync.ntpfake import Step, make
from youbotloc.timesync.check import check
from youbotloc.timesync.client import SntpClient

MS = 1_000_000
TRUTH = 7 * MS


def test_the_offset_is_the_window_mean_and_the_min_delay_sample_is_beside_it() -> None:
    # one-way delays (out, back) in ms; a sample's error is (out - back) / 2:
    # +0.5, -0.5, +0.3 (the smallest round trip, 1.2 ms), -0.6; their mean is -0.075 ms
    host, _remote, transport = make(offset_ns=TRUTH)
    transport.queue(Step(out_ns=int(o * MS), back_ns=int(b * MS), hold_ns=0)
                    for o, b in [(1.2, 0.2), (0.2, 1.2), (0.9, 0.3), (0.3, 1.5)])
    client = SntpClient(transport, host, host)
    r = check(client, host, count=4, interval_s=1.0, burst=1, max_offset_ms=10.0)
    assert r["used"] == 4 and r["lost"] == 0
    assert r["offset_ns"] - TRUTH == pytest.approx(-0.075 * MS, abs=1_000)
    assert r["min_delay_offset_ns"] - TRUTH == pytest.approx(0.3 * MS, abs=1_000)
    assert r["delay_ns"] == pytest.approx(1.2 * MS, abs=1_000)
    # half the smallest round trip: what a fully one-sided path could hide
    assert r["asymmetry_bound_ns"] == pytest.approx(0.6 * MS, abs=1_000)
    assert r["ok"]


def test_a_queued_sample_is_left_out_of_the_offset() -> None:
    host, _remote, transport = make(offset_ns=TRUTH)
    steps = [(0.5, 0.5)] * 7 + [(0.5, 20.5)]  # the last reply waited 20 ms in a queue
    transport.queue(Step(out_ns=int(o * MS), back_ns=int(b * MS), hold_ns=0) for o, b in steps)
    r = check(SntpClient(transport, host, host), host, count=8, interval_s=1.0, burst=1,
              max_offset_ms=10.0)
    assert r["used"] == 7
    assert abs(r["offset_ns"] - TRUTH) < 1_000  # the queued sample's -10 ms is not in it
