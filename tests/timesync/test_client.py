"""SntpClient against an in-process server on virtual clocks."""

from __future__ import annotations

import pytest

from tests.timesync.ntpfake import Step, make
from youbotloc.clock import DriftingClock, VirtualClock
from youbotloc.config import TimesyncConfig
from youbotloc.errors import TimeSyncError
from youbotloc.registry import DeviceContext
from youbotloc.timesync.client import Measurement, SntpClient, make_client
from youbotloc.timesync.errors import (
    BadReplyError,
    KissOfDeathError,
    NoReplyError,
    OriginateMismatchError,
    UnsynchronisedServerError,
)
from youbotloc.timesync.transport import UdpTransport, make_transport, parse_hostport


def test_symmetric_path_measures_exact_offset_and_delay() -> None:
    host, _, tr = make(offset_ns=2_500_000_000)
    c = SntpClient(tr, host, host)
    m = c.measure()
    assert m.offset_ns == 2_500_000_000
    assert m.delay_ns == 200_000
    assert m.stratum == 8 and m.ref_id == "127.127.1.1" and m.server == "fake:123"
    assert m.realtime_minus_mono_ns == 0
    assert m.remote_minus_mono_ns == m.offset_ns
    assert m.t1_unix_ns < m.t_mono_ns < m.t4_unix_ns


def test_remote_behind_gives_negative_offset() -> None:
    host, _, tr = make(offset_ns=-7_000_000)
    assert SntpClient(tr, host, host).measure().offset_ns == -7_000_000


def test_asymmetric_path_error_is_half_the_asymmetry() -> None:
    host, _, tr = make(offset_ns=1_000_000)
    tr.queue([Step(out_ns=900_000, back_ns=100_000)])
    m = SntpClient(tr, host, host).measure()
    assert m.offset_ns - 1_000_000 == (900_000 - 100_000) // 2
    assert m.delay_ns == 1_000_000


def test_realtime_and_monotonic_differ() -> None:
    mono = VirtualClock(5 * 10 ** 9)
    rt = DriftingClock(mono, offset_ns=1_797_000_000 * 10 ** 9, name="host_realtime")
    remote = DriftingClock(mono, offset_ns=1_797_000_000 * 10 ** 9 + 3_000_000)
    from tests.timesync.ntpfake import FakeNtpTransport
    tr = FakeNtpTransport(mono, remote)
    m = SntpClient(tr, rt, mono).measure()
    assert m.offset_ns == 3_000_000
    assert m.realtime_minus_mono_ns == 1_797_000_000 * 10 ** 9
    # remote minus mono is what maps remote stamps onto host_mono
    assert m.remote_minus_mono_ns == remote.now_ns() - mono.now_ns()


def test_burst_keeps_minimum_delay_sample() -> None:
    host, _, tr = make(offset_ns=0)
    tr.queue([Step(out_ns=5_000_000, back_ns=100_000), Step(out_ns=50_000, back_ns=50_000),
              Step(action="drop"), Step(out_ns=3_000_000, back_ns=3_000_000)])
    m = SntpClient(tr, host, host).burst(4)
    assert m.delay_ns == 100_000
    assert m.offset_ns == 0
    assert tr.calls == 4


def test_burst_survives_losses_but_not_all() -> None:
    host, _, tr = make()
    tr.queue([Step(action="drop"), Step(action="stale"), Step()])
    assert SntpClient(tr, host, host).burst(3).delay_ns == 200_000
    tr.queue([Step(action="drop")] * 3)
    with pytest.raises(NoReplyError, match="no NTP reply from fake:123"):
        SntpClient(tr, host, host).burst(3)


def test_no_reply() -> None:
    host, _, tr = make()
    tr.queue([Step(action="drop")])
    with pytest.raises(NoReplyError):
        SntpClient(tr, host, host, timeout_s=0.1).measure()


def test_kiss_of_death_stops_burst() -> None:
    host, _, tr = make()
    tr.queue([Step(action="kod"), Step(), Step()])
    with pytest.raises(KissOfDeathError, match="RATE"):
        SntpClient(tr, host, host).burst(3)
    assert tr.calls == 1


def test_unsynchronised_server() -> None:
    host, _, tr = make()
    tr.queue([Step(action="unsync")])
    with pytest.raises(UnsynchronisedServerError, match="stratum 16"):
        SntpClient(tr, host, host).measure()


def test_stale_reply() -> None:
    host, _, tr = make()
    tr.queue([Step(action="stale")])
    with pytest.raises(OriginateMismatchError):
        SntpClient(tr, host, host).measure()


def test_garbage_reply() -> None:
    host, _, tr = make()
    tr.queue([Step(action="garbage")])
    with pytest.raises(BadReplyError):
        SntpClient(tr, host, host).measure()


def test_measurement_dict_round_trip() -> None:
    host, _, tr = make(offset_ns=123)
    m = SntpClient(tr, host, host).measure()
    assert Measurement.from_dict(m.to_dict()) == m
    d = m.to_dict()
    d["offset_ns"] = 1.5
    with pytest.raises(TimeSyncError, match="offset_ns"):
        Measurement.from_dict(d)
    del d["offset_ns"]
    with pytest.raises(TimeSyncError, match="lacks"):
        Measurement.from_dict(d)


@pytest.mark.parametrize(("text", "want"), [
    ("10.0.0.5", ("10.0.0.5", 123)), ("youbot:11123", ("youbot", 11123)),
    ("[::1]:5000", ("::1", 5000)), ("::1", ("::1", 123)), ("[fe80::1]", ("fe80::1", 123)),
])
def test_parse_hostport(text: str, want: tuple[str, int]) -> None:
    assert parse_hostport(text) == want


@pytest.mark.parametrize("text", ["", ":123", "host:x", "host:0", "host:70000", "[::1"])
def test_parse_hostport_bad(text: str) -> None:
    with pytest.raises(TimeSyncError):
        parse_hostport(text)


def test_make_transport_choices() -> None:
    ctx = DeviceContext()
    assert make_transport(TimesyncConfig(remote="none"), ctx) is None
    assert make_client(TimesyncConfig(remote="none"), ctx) is None
    tr = make_transport(TimesyncConfig(remote="127.0.0.1:11123"), ctx)
    assert isinstance(tr, UdpTransport) and (tr.host, tr.port) == ("127.0.0.1", 11123)
    with pytest.raises(TimeSyncError, match="no simulated youBot PC"):
        make_transport(TimesyncConfig(remote="sim"), ctx)


def test_make_client_sim_uses_world_transport() -> None:
    host, _, fake = make(offset_ns=42_000)

    class World:
        def ntp_transport(self) -> object:
            return fake

    ctx = DeviceContext(clock=host)
    ctx.shared("sim.world", World)
    c = make_client(TimesyncConfig(remote="sim"), ctx)
    assert c is not None and c.server == "sim"
    assert c.measure().offset_ns == 42_000


def test_negative_round_trip() -> None:
    host, _, tr = make()
    # zero network delay and a hold time: a fast remote clock makes the round trip -0.x ns
    tr.remote.drift_ppm = 500.0
    tr.queue([Step(out_ns=0, back_ns=0, hold_ns=1_000_000)])
    assert SntpClient(tr, host, host).measure().delay_ns == 0
    tr.remote.drift_ppm = 0.0
    host.advance(10 ** 9)

    class Broken:
        name = "broken"

        def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
            from youbotloc.timesync import sntp
            t = host.now_ns()
            return sntp.build_reply(request, t, t + 5_000_000_000)  # holds 5 s, returns at once

    with pytest.raises(BadReplyError, match="negative round trip"):
        SntpClient(Broken(), host, host).measure()


def test_check_refuses_a_server_whose_time_goes_backwards() -> None:
    from youbotloc.timesync.check import check

    class Scripted:
        """Two exchanges; the second request reaches the server 5 ms (server time) before the
        first reply left it: the server's clock was stepped back between them."""

        def __init__(self) -> None:
            s = 10**12
            self.out = [
                Measurement(s, s + 100, s + 200, s + 300, 1_000, 0, 0, 300, 8, "LOCL", "x:123"),
                Measurement(s + 10_000_000, s - 4_999_800, s - 4_999_700, s + 10_000_300,
                            10_001_000, 0, 0, 300, 8, "LOCL", "x:123"),
            ]

        def burst(self, n: int = 4) -> Measurement:
            return self.out.pop(0)

    with pytest.raises(TimeSyncError, match="server time went backwards by 5.000 ms"):
        check(Scripted(), VirtualClock(), count=2, interval_s=0.0, burst=1,
              max_offset_ms=10.0)
