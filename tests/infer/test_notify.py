"""The sd_notify client against a fake NOTIFY_SOCKET."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fakes.notify_socket import NotifySocket
from youbotloc.infer.notify import Notifier


@pytest.fixture
def sock(tmp_path: Path) -> Iterator[NotifySocket]:
    s = NotifySocket(tmp_path / "notify", watchdog_usec=2_000_000)
    yield s
    s.close()


def test_messages_arrive_as_key_value_lines(sock: NotifySocket) -> None:
    n = Notifier(sock.env)
    assert n.enabled
    assert n.ready(status="loaded")
    assert n.status("12.0 fps")
    assert n.watchdog()
    assert n.stopping()
    assert sock.wait_for("STOPPING") == {"STOPPING": "1"}
    seen = [m for _, m in sock.messages]
    assert seen == [{"READY": "1", "STATUS": "loaded"}, {"STATUS": "12.0 fps"},
                    {"WATCHDOG": "1"}, {"STOPPING": "1"}]
    n.close()


def test_abstract_namespace_socket() -> None:
    name = f"youbotloc-test-{os.getpid()}"
    s = NotifySocket(abstract=name)
    try:
        n = Notifier(s.env)
        assert s.env["NOTIFY_SOCKET"].startswith("@")
        n.ready()
        assert s.wait_for("READY") == {"READY": "1"}
    finally:
        s.close()


def test_watchdog_interval_is_half_the_timeout(sock: NotifySocket) -> None:
    assert Notifier(sock.env).watchdog_interval_ns == 1_000_000_000


def test_watchdog_for_another_pid_is_ignored(sock: NotifySocket) -> None:
    env = dict(sock.env, WATCHDOG_PID=str(os.getpid() + 1))
    assert Notifier(env).watchdog_interval_ns == 0


@pytest.mark.parametrize("env", [{}, {"NOTIFY_SOCKET": "relative/path"}, {"WATCHDOG_USEC": "x"}])
def test_outside_systemd_everything_is_a_noop(env: dict[str, str]) -> None:
    n = Notifier(env)
    assert not n.enabled
    assert not n.ready()
    assert not n.watchdog()
    assert n.watchdog_interval_ns == 0


def test_a_vanished_socket_does_not_raise(tmp_path: Path) -> None:
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.enabled
    assert not n.ready()


def test_keepalive_pings_during_startup_work(tmp_path: Path) -> None:
    import time
    s = NotifySocket(tmp_path / "ka", watchdog_usec=100_000)
    try:
        n = Notifier(s.env)
        with n.keepalive():
            time.sleep(0.32)  # e.g. loading the model
        time.sleep(0.1)
        count = len(s.with_key("WATCHDOG"))
        assert 3 <= count <= 8  # every 50 ms
        time.sleep(0.15)
        assert len(s.with_key("WATCHDOG")) == count  # stopped with the block
    finally:
        s.close()
    with Notifier({}).keepalive():  # no watchdog: nothing happens
        pass
