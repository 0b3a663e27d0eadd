"""NtpServer on loopback, measured by the client over real UDP."""

from __future__ import annotations

import socket

import pytest

from youbotloc.clock import DriftingClock, MonotonicClock, RealtimeClock
from youbotloc.errors import DeviceIOError
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.server import NtpServer
from youbotloc.timesync.transport import UdpTransport

pytestmark = pytest.mark.timeout(30)


def test_server_serves_its_clock() -> None:
    remote = DriftingClock(RealtimeClock(), offset_ns=1_500_000_000, drift_ppm=0.0)
    with NtpServer(remote, port=0, stratum=5) as srv:
        host, port = srv.address
        with UdpTransport(host, port) as tr:
            c = SntpClient(tr, RealtimeClock(), MonotonicClock(), timeout_s=1.0)
            m = c.burst(4)
        assert abs(m.offset_ns - 1_500_000_000) < 1_000_000
        assert m.stratum == 5
        assert srv.stats.replies >= 4


def test_server_drops_garbage_and_keeps_serving() -> None:
    with NtpServer(port=0) as srv:
        host, port = srv.address
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"hello", (host, port))
            s.sendto(bytes(48), (host, port))  # mode 0
        c = SntpClient(UdpTransport(host, port), RealtimeClock(), MonotonicClock(),
                       timeout_s=1.0)
        assert abs(c.measure().offset_ns) < 1_000_000
        assert srv.stats.bad == 2


def test_server_port_in_use() -> None:
    with NtpServer(port=0) as srv:
        _, port = srv.address
        with pytest.raises(DeviceIOError, match="cannot bind"):
            NtpServer(port=port).start()


def test_server_rejects_bad_stratum() -> None:
    with pytest.raises(ValueError):
        NtpServer(stratum=0)
