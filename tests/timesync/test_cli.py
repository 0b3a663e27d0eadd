"""``youbotloc timesync check|fit|serve`` and the doctor checks, against an in-process server."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.timesync.test_model import scripted
from youbotloc.cli import main
from youbotloc.clock import DriftingClock, RealtimeClock
from youbotloc.config import TimesyncConfig, default_config
from youbotloc.timesync.chrony import parse_tracking
from youbotloc.timesync.doctor import chrony_check, doctor_checks, offset_check
from youbotloc.timesync.model import write_measurements
from youbotloc.timesync.server import NtpServer

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def server() -> Iterator[NtpServer]:
    with NtpServer(port=0) as srv:
        yield srv


@pytest.fixture
def far_server() -> Iterator[NtpServer]:
    with NtpServer(DriftingClock(RealtimeClock(), offset_ns=-40_000_000), port=0) as srv:
        yield srv


def addr(srv: NtpServer) -> str:
    host, port = srv.address
    return f"{host}:{port}"


def test_check_ok(server: NtpServer, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["timesync", "check", addr(server), "--count", "4", "--interval", "0.05"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "stratum 8" in out and "result   ok" in out and out.count("\n") >= 9


def test_check_above_threshold_exits_1(far_server: NtpServer,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["timesync", "check", addr(far_server), "--count", "3", "--interval", "0.02",
               "--json"])
    r = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert r["ok"] is False
    assert abs(r["offset_ns"] + 40_000_000) < 1_000_000  # remote behind: negative
    assert len(r["samples"]) == 3 and r["stratum"] == 8
    assert main(["timesync", "check", addr(far_server), "--count", "2", "--interval", "0",
                 "--max-offset-ms", "100"]) == 0


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A UDP port held by a socket that never answers: no NTP server there, and no other test
    can take the port while this one uses it (a port found free and closed could be)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        yield int(sock.getsockname()[1])


def test_check_no_server_is_a_one_line_error(capsys: pytest.CaptureFixture[str],
                                             silent_port: int) -> None:
    rc = main(["timesync", "check", f"127.0.0.1:{silent_port}", "--count", "2",
               "--interval", "0", "--timeout", "0.1"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "no NTP" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv", [["--count", "0"], ["--burst", "0"], ["--timeout", "0"]])
def test_check_bad_arguments(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["timesync", "check", "127.0.0.1:9", *argv]) == 2
    assert "must" in capsys.readouterr().err


def test_check_bad_address(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["timesync", "check", "host:notaport"]) == 2
    assert "port" in capsys.readouterr().err


def test_fit_session_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_measurements(tmp_path / "clock.jsonl", scripted(n=40))
    assert main(["timesync", "fit", str(tmp_path), "--json"]) == 0
    model = json.loads(capsys.readouterr().out)
    assert abs(model["drift"] * 1e6 - 40.0) < 0.5
    assert main(["timesync", "fit", str(tmp_path / "clock.jsonl")]) == 0
    assert "drift +40" in capsys.readouterr().out
    assert main(["timesync", "fit", str(tmp_path / "nope.jsonl")]) == 2


def test_serve_answers(tmp_path: Path) -> None:
    proc = _serve()
    try:
        port = _wait_serving(proc)  # the port it bound (0 asked: no reuse race)
        assert main(["timesync", "check", f"127.0.0.1:{port}", "--count", "1", "--timeout",
                     "2"]) == 0
    finally:
        proc.kill()
        proc.wait(5)


def test_doctor_offset_checks(server: NtpServer, far_server: NtpServer, silent_port: int) -> None:
    import dataclasses
    cfg = default_config()
    ok = offset_check(dataclasses.replace(cfg, timesync=TimesyncConfig(remote=addr(server))))
    assert ok.status == "ok" and "stratum 8" in ok.detail
    far = offset_check(dataclasses.replace(cfg, timesync=TimesyncConfig(remote=addr(far_server))))
    assert far.status == "fail" and "-40." in far.detail and far.fix
    gone = offset_check(dataclasses.replace(cfg, timesync=TimesyncConfig(
        remote=f"127.0.0.1:{silent_port}", timeout_s=0.1)))
    assert gone.status == "fail" and "shim" in gone.fix
    none = offset_check(dataclasses.replace(cfg, timesync=TimesyncConfig(remote="none")))
    assert none.status == "skip"
    assert len(doctor_checks(dataclasses.replace(cfg, timesync=TimesyncConfig(
        remote="none")))) == 2


def test_doctor_chrony_check() -> None:
    assert chrony_check(None).status == "skip"
    t = parse_tracking("7F000001,127.0.0.1,9,1.0,0.000010,0,0,0,0,0,0,0,1,Normal")
    c = chrony_check(t)
    assert c.status == "ok" and "10.0 us slow" in c.detail
    u = parse_tracking("00000000,,0,0,0,0,0,0,0,0,0,0,0,Not synchronised")
    assert chrony_check(u).status == "warn"


def test_check_simulated_youbot_pc(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("youbotloc.sim.ntp")
    cfg = default_config()
    rc = main(["timesync", "check", "sim", "--count", "3", "--json", "--max-offset-ms", "1e6"])
    r = json.loads(capsys.readouterr().out)
    assert rc == 0 and r["server"] == "sim"
    # delay is the simulated network's; the offset its configured remote clock offset
    assert abs(r["offset_ns"] / 1e9 - cfg.sim.remote_clock_offset_s) < 1e-3


def _serve(preexec_fn: Callable[[], object] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "youbotloc", "timesync", "serve", "--port",
                             "0", "--duration", "30"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn)


def _wait_serving(proc: subprocess.Popen[str]) -> int:
    """The port from the server's 'serving NTP on HOST:PORT' line."""
    import re
    assert proc.stderr is not None
    for _ in range(5):  # a log line may come first
        line = proc.stderr.readline()
        m = re.search(r"serving NTP on [\d.]+:(\d+)", line)
        if m:
            return int(m.group(1))
    raise AssertionError(f"no 'serving NTP' line; last: {line!r}")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_serve_stops_on_signals_with_its_summary(sig: str) -> None:
    import signal
    # SIGINT inherited as ignored (nohup, some service managers) must still stop it
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sig == "SIGINT" else None
    proc = _serve(preexec_fn=pre)
    try:
        _wait_serving(proc)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0
        assert "answered 0 queries" in err and "Traceback" not in err
    finally:
        proc.kill()
        proc.wait(5)


@pytest.mark.parametrize("argv", [["--port", "70000"], ["--port", "-1"],
                                  ["--duration", "nan"], ["--duration", "inf"],
                                  ["--duration", "0"]])
def test_serve_bad_arguments_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["timesync", "serve", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and ("must" in err or "finite" in err)


@pytest.mark.parametrize("argv", [["--interval", "nan"], ["--timeout", "inf"]])
def test_check_non_finite_arguments(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["timesync", "check", "127.0.0.1:9", *argv]) == 2
    err = capsys.readouterr().err
    assert "expected a finite number" in err and err.count("\n") == 1
