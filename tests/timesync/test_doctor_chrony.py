"""``youbotloc doctor``'s chrony check against real chronyd processes on loopback, started on
ports that somebody else took first (the chrony fakes then move on to free ones)."""

from __future__ import annotations

import contextlib
import itertools
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import require_tool
from tests.fakes import chrony
from tests.fakes.chrony import ChronyClient, ChronyServer
from youbotloc.timesync.chrony import read_tracking
from youbotloc.timesync.doctor import chrony_check

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def taken(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[socket.socket]]:
    """Every other port the chrony fakes pick (the first of each) is already held by another
    socket, as when a parallel test got it first; yields those sockets."""
    held: list[socket.socket] = []
    real = chrony.free_udp_port
    picks = itertools.count()

    def pick() -> int:
        if next(picks) % 2:
            return real()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        held.append(s)
        return int(s.getsockname()[1])
    monkeypatch.setattr(chrony, "free_udp_port", pick)
    yield held
    for s in held:
        s.close()


def test_chrony_check_reads_the_right_chronyd(tmp_path: Path, taken: list[socket.socket],
                                              chrony_stack: contextlib.ExitStack) -> None:
    require_tool("chronyd")
    require_tool("chronyc")
    srv = chrony_stack.enter_context(ChronyServer(tmp_path / "srv"))
    cli = chrony_stack.enter_context(ChronyClient(tmp_path / "cli", srv.port, poll=-3))
    first_server, first_cmd = (int(s.getsockname()[1]) for s in taken)
    assert srv.port != first_server and cli.cmdport != first_cmd
    assert srv.holds_udp_port(srv.port) and not srv.holds_udp_port(first_server)
    assert cli.holds_udp_port(cli.cmdport)
    cli.wait_synchronised()
    c = chrony_check(read_tracking(host="127.0.0.1", port=cli.cmdport))
    assert c.status == "ok" and "127.0.0.1" in c.detail, c


def test_a_fixed_port_that_is_taken_is_an_error(tmp_path: Path) -> None:
    require_tool("chronyd")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
        with pytest.raises(RuntimeError, match=f"port {port} is taken"):
            ChronyServer(tmp_path, port=port).start()
