"""The fault relay of tests/fakes/netfault.py on its own: each fault does what it says, the
counters add up, the same seed gives the same fates, and it refuses anything but loopback."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Iterator

import pytest

from tests.fakes.netfault import TO_CLIENT, TO_SERVER, FaultRelay, Faults
from tests.fakes.waiting import wait_until
from youbotloc.udp import UdpService

pytestmark = pytest.mark.timeout(60)


class Echo(UdpService):
    """Sends every datagram back where it came from (the server behind the relay)."""

    def __init__(self) -> None:
        super().__init__("127.0.0.1", 0, what="echo")
        #: ``time.monotonic_ns()`` when each datagram arrived
        self.arrivals: list[int] = []

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            self.arrivals.append(time.monotonic_ns())
            self._sock.sendto(data, addr)


@pytest.fixture
def echo() -> Iterator[Echo]:
    with Echo() as e:
        yield e


def _client(relay: FaultRelay) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.connect(relay.address)
    s.settimeout(0.5)
    return s


def _numbers(sock: socket.socket, until_quiet_s: float = 0.3) -> list[int]:
    """What came back (in order of arrival) until nothing came for ``until_quiet_s`` (0: only
    what is waiting now)."""
    got: list[int] = []
    sock.settimeout(until_quiet_s)  # 0: non-blocking
    while True:
        try:
            got.append(struct.unpack(">I", sock.recv(64))[0])
        except (TimeoutError, BlockingIOError):
            return got


def _send(sock: socket.socket, n: int, spacing_s: float = 0.0005) -> list[int]:
    """Send 0..n-1; what came back meanwhile (read as it comes: no socket buffer fills)."""
    got: list[int] = []
    for i in range(n):
        sock.send(struct.pack(">I", i))
        time.sleep(spacing_s)
        got += _numbers(sock, 0.0)
    return got


def test_loss_is_counted_and_the_same_seed_loses_the_same_datagrams(echo: Echo) -> None:
    runs = []
    for _ in range(2):
        with FaultRelay(echo.address, to_server=Faults(loss=0.1), seed=7) as relay:
            c = _client(relay)
            got = _send(c, 300)
            got += _numbers(c)
            st = relay.snapshot()
            c.close()
        assert st.to_server.received == 300
        assert st.to_server.lost == 300 - len(got) and 10 <= st.to_server.lost <= 60
        assert st.to_client.received == st.to_client.forwarded == len(got)
        assert got == sorted(got)  # no delay, no reordering
        runs.append(got)
    assert runs[0] == runs[1]
    with FaultRelay(echo.address, to_server=Faults(loss=0.1), seed=8) as relay:
        c = _client(relay)
        assert _send(c, 300) + _numbers(c) != runs[0]
        c.close()


def _one_way(c: socket.socket, echo: Echo, n: int) -> list[tuple[float, float]]:
    """(there, back) seconds of ``n`` echoes, one after the other, split at the echo."""
    out = []
    for i in range(n):
        t0 = time.monotonic_ns()
        c.send(struct.pack(">I", i))
        c.recv(64)
        t2 = time.monotonic_ns()
        t1 = echo.arrivals[-1]
        out.append(((t1 - t0) / 1e9, (t2 - t1) / 1e9))
    return out


def test_asymmetric_delay_is_one_way_each(echo: Echo) -> None:
    with FaultRelay(echo.address, to_server=Faults(delay_s=0.03),
                    to_client=Faults(delay_s=0.01)) as relay:
        c = _client(relay)
        legs = _one_way(c, echo, 5)
        c.close()
    # never early; late only by scheduling (a loaded machine: a few ms)
    assert all(0.030 <= there <= 0.045 and 0.010 <= back <= 0.025 for there, back in legs)


def test_jitter_stays_in_its_bounds(echo: Echo) -> None:
    with FaultRelay(echo.address, to_server=Faults(delay_s=0.02, jitter_s=0.01), seed=3) as relay:
        c = _client(relay)
        there = [t for t, _ in _one_way(c, echo, 20)]
        c.close()
    assert min(there) >= 0.010 and max(there) <= 0.045  # 20 ms +- 10 ms, plus scheduling
    assert max(there) - min(there) >= 0.005  # it does spread


def test_duplicates_and_reordering_are_made_and_counted(echo: Echo) -> None:
    with FaultRelay(echo.address, to_client=Faults(duplicate=0.2, reorder=0.2, reorder_s=0.01),
                    seed=11) as relay:
        c = _client(relay)
        got = _send(c, 200, spacing_s=0.002)
        got += _numbers(c)
        st = relay.snapshot().of(TO_CLIENT)
        c.close()
    assert st.received == 200 and st.dropped == 0
    assert len(got) == 200 + st.duplicated == st.forwarded
    assert 20 <= st.duplicated <= 65 and 20 <= st.reordered <= 65
    assert sorted(set(got)) == list(range(200))
    late = sum(1 for a, b in zip(got, got[1:]) if b < a)
    assert late >= 10


def test_an_outage_drops_both_ways_then_the_link_is_back(echo: Echo) -> None:
    with FaultRelay(echo.address) as relay:
        c = _client(relay)
        start, end = relay.outage(0.3)
        assert relay.in_outage()
        assert _send(c, 20, spacing_s=0.001) + _numbers(c, 0.1) == []
        assert wait_until(lambda: not relay.in_outage(), 2.0)
        assert _send(c, 5) + _numbers(c) == [0, 1, 2, 3, 4]
        st = relay.snapshot()
        c.close()
    assert st.to_server.outage == 20 and st.to_server.dropped == 20
    assert end - start == 300_000_000


def test_an_outage_cuts_replies_already_on_their_way_back(echo: Echo) -> None:
    """A reply that reaches the relay during the outage is lost too (the server→client way)."""
    with FaultRelay(echo.address, to_server=Faults(delay_s=0.05)) as relay:
        c = _client(relay)
        c.send(b"\x00\x00\x00\x01")
        relay.outage(0.2, after_s=0.03)  # the request passes; its echo comes back inside
        assert _numbers(c, 0.4) == []
        st = relay.snapshot()
        c.close()
    assert st.to_server.forwarded == 1 and st.to_client.outage == 1


def test_it_stops_by_itself(echo: Echo) -> None:
    relay = FaultRelay(echo.address, lifetime_s=0.2).start()
    try:
        relay.wait(3.0)
        assert relay._thread is not None and not relay._thread.is_alive()
    finally:
        relay.stop()


def test_bounded_in_flight(echo: Echo) -> None:
    with FaultRelay(echo.address, to_server=Faults(delay_s=0.5), max_queue=10) as relay:
        c = _client(relay)
        _send(c, 30, spacing_s=0.0)
        assert wait_until(lambda: relay.snapshot().to_server.received == 30)
        st = relay.snapshot().of(TO_SERVER)
        c.close()
    assert st.overflow == 20


@pytest.mark.parametrize("upstream, host", [(("10.0.0.1", 9), "127.0.0.1"),
                                            (("127.0.0.1", 9), "0.0.0.0")])
def test_loopback_only(upstream: tuple[str, int], host: str) -> None:
    with pytest.raises(ValueError, match="loopback only"):
        FaultRelay(upstream, host=host)


@pytest.mark.parametrize("bad", [{"loss": 1.5}, {"delay_s": -1.0}, {"jitter_s": float("nan")},
                                 {"duplicate": -0.1}])
def test_faults_are_checked(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        Faults(**bad)
