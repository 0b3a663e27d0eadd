"""Against real chronyd on loopback (skipped without chronyd/faketime unless
YOUBOTLOC_REQUIRE_TOOLS=1), plus chronyc output parsing with a stand-in runner."""

from __future__ import annotations

import contextlib
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import require_tool
from tests.fakes.chrony import ChronyClient, ChronyServer
from youbotloc.clock import MonotonicClock, RealtimeClock
from youbotloc.timesync.chrony import parse_sources, parse_tracking, read_sources, read_tracking
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.errors import NoReplyError
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.transport import UdpTransport

pytestmark = pytest.mark.timeout(60)

TRACKING = ("7F000001,127.0.0.1,9,1797071446.285865633,-0.000001165,0.000002000,"
            "0.000003000,3.225,-0.001,0.129,0.013639022,0.001100737,64.2,Normal\n")
SOURCES = "^,*,127.0.0.1,8,0,377,1,0.000000425,0.000000649,0.000003075\n"


class Runner:
    def __init__(self, stdout: str = "", rc: int = 0, exc: Exception | None = None) -> None:
        self.stdout, self.rc, self.exc = stdout, rc, exc
        self.cmds: list[list[str]] = []

    def __call__(self, cmd: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
        self.cmds.append(cmd)
        if self.exc is not None:
            raise self.exc
        return subprocess.CompletedProcess(cmd, self.rc, self.stdout, "506 Cannot talk to daemon")


def test_parse_tracking_fields_and_signs() -> None:
    t = parse_tracking(TRACKING)
    assert (t.ref_id, t.name, t.stratum) == ("7F000001", "127.0.0.1", 9)
    assert t.system_time_ns == -1165  # chrony: negative = fast
    assert t.ntp_offset_ns == -1165  # NTP time minus system time: the system is ahead
    assert "1.2 us fast" in t.describe()
    assert t.frequency_ppm == 3.225 and t.leap == "Normal" and t.synchronised
    assert t.root_delay_ns == 13_639_022 and t.update_interval_s == 64.2


def test_parse_sources_sign() -> None:
    (s,) = parse_sources(SOURCES)
    assert (s.mode, s.state, s.reach, s.stratum) == ("^", "*", 0o377, 8)
    assert s.measured_offset_ns == 649 and s.ntp_offset_ns == -649


def test_parse_errors() -> None:
    with pytest.raises(ValueError, match="14 fields"):
        parse_tracking("a,b,c")
    with pytest.raises(ValueError, match="10 fields"):
        parse_sources("a,b")


def test_read_tracking_with_runner() -> None:
    r = Runner(TRACKING)
    t = read_tracking(r, host="127.0.0.1", port=11323)
    assert t is not None and t.stratum == 9
    assert r.cmds[0] == ["chronyc", "-c", "-n", "-h", "127.0.0.1", "-p", "11323", "tracking"]
    assert read_tracking(Runner(rc=1)) is None  # chronyd not running
    assert read_tracking(Runner(exc=FileNotFoundError("chronyc"))) is None  # not installed
    assert read_tracking(Runner("garbage")) is None
    assert read_sources(Runner(SOURCES)) is not None


def _client(port: int) -> SntpClient:
    return SntpClient(UdpTransport("127.0.0.1", port), RealtimeClock(), MonotonicClock(),
                      timeout_s=1.0)


def test_real_chronyd_server(tmp_path: Path, chrony_stack: contextlib.ExitStack) -> None:
    require_tool("chronyd")
    srv = chrony_stack.enter_context(ChronyServer(tmp_path))
    m = _client(srv.port).burst(4)
    assert m.stratum == 8 and m.ref_id == "127.127.1.1"
    assert abs(m.offset_ns) < 1_000_000  # same host clock
    assert 0 < m.delay_ns < 10_000_000
    assert m.server == f"127.0.0.1:{srv.port}"


def test_real_chronyd_under_faketime_offset_within_1ms(
        tmp_path: Path, chrony_stack: contextlib.ExitStack) -> None:
    require_tool("chronyd")
    require_tool("faketime")
    srv = chrony_stack.enter_context(ChronyServer(tmp_path, faketime="+2.5s"))
    c = _client(srv.port)
    ms = [c.burst(3) for _ in range(5)]
    for m in ms:
        assert abs(m.offset_ns - 2_500_000_000) < 1_000_000
    model = ClockModel.fit(ms)
    assert abs(model.ntp_offset_ns - 2_500_000_000) < 1_000_000
    # the remote is ahead: a stamp the remote takes now maps to a local time 2.5 s earlier
    rt, mono = RealtimeClock(), MonotonicClock()
    m0 = mono.now_ns()
    r_now = rt.now_ns()
    rmm = r_now - m0
    remote_stamp = r_now + 2_500_000_000  # what the faked clock reads now
    local = model.to_local(remote_stamp)
    assert local < remote_stamp - rmm
    assert abs(local - m0) < 1_000_000


def test_chrony_client_view_agrees_in_sign(tmp_path: Path,
                                           chrony_stack: contextlib.ExitStack) -> None:
    require_tool("chronyd")
    require_tool("chronyc")
    require_tool("faketime")
    srv = chrony_stack.enter_context(ChronyServer(tmp_path, faketime="+2.5s"))
    cli = chrony_stack.enter_context(ChronyClient(tmp_path, srv.port, poll=-3))
    cli.wait_synchronised(timeout_s=20.0)
    tr = read_tracking(host="127.0.0.1", port=cli.cmdport)
    assert tr is not None and tr.stratum == 9
    # chronyd -x never steps the clock: it reports the system clock 2.5 s slow of NTP time
    assert abs(tr.ntp_offset_ns - 2_500_000_000) < 1_000_000
    ours = _client(srv.port).burst(4)
    assert abs(ours.offset_ns - tr.ntp_offset_ns) < 1_000_000
    srcs = read_sources(host="127.0.0.1", port=cli.cmdport)
    assert srcs and srcs[0].name == "127.0.0.1" and srcs[0].stratum == 8


def test_chronyd_stopped_means_no_reply(tmp_path: Path) -> None:
    require_tool("chronyd")
    srv = ChronyServer(tmp_path).start()
    port = srv.port
    srv.stop()
    assert srv.proc is None
    with pytest.raises(NoReplyError):
        _client(port).measure()
