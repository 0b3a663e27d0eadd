"""Real chronyd processes on loopback for tests and the benchmark.

Not a fake of chrony's protocol: it starts Debian's ``chronyd`` with ``-x`` (it never touches
the system clock) on a free high port, optionally under ``faketime`` so it serves a clock with a
known offset. Startup is awaited by polling (bounded); every process is killed on stop, and the
pytest fixtures stop them in finalizers.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO, Self

import pytest

from youbotloc.timesync import sntp
from youbotloc.timesync.transport import UdpTransport


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (and may be taken by now).

    chronyd cannot be handed a bound socket, and port 0 turns its server off, so it is given
    such a port; :meth:`Chronyd.holds_udp_port` then tells whether chronyd really got it, and
    :class:`ChronyServer` and :class:`ChronyClient` move on to another one when it did not.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _udp_socket_inodes(port: int) -> set[str]:
    """The inodes of the UDP sockets bound to 127.0.0.1:``port`` (from /proc/net/udp)."""
    want = f"0100007F:{port:04X}"
    out = set()
    with contextlib.suppress(OSError):
        for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
            f = line.split()
            if len(f) > 9 and f[1] == want:
                out.add(f[9])
    return out


def _session_pids(sid: int) -> list[int]:
    """The processes of session ``sid`` (chronyd, or faketime and the chronyd it runs)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        if int(fields[3]) == sid:  # state ppid pgrp session
            pids.append(int(d.name))
    return pids


class Chronyd:
    """One chronyd process.

    Args:
        workdir: where the config, pid file and log go.
        lines: configuration directives (pidfile and driftfile are added).
        faketime: a libfaketime spec (``"+2.5s"``) to run chronyd under ``faketime -f``.
        name: for the file names.
    """

    start_timeout_s = 10.0

    def __init__(self, workdir: Path, lines: list[str], *, faketime: str | None = None,
                 name: str = "chronyd") -> None:
        self.workdir = Path(workdir)
        self.name = name
        self.faketime = faketime
        self.conf = self.workdir / f"{name}.conf"
        self.log_path = self.workdir / f"{name}.log"
        self.lines = [*lines, f"pidfile {self.workdir / (name + '.pid')}",
                      f"driftfile {self.workdir / (name + '.drift')}"]
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: BinaryIO | None = None

    def command(self) -> list[str]:
        chronyd = shutil.which("chronyd") or "/usr/sbin/chronyd"
        cmd = [chronyd, "-x", "-d", "-f", str(self.conf)]
        if os.getuid() != 0:
            cmd.insert(1, "-U")
        if self.faketime is not None:
            cmd = [shutil.which("faketime") or "faketime", "-f", self.faketime, *cmd]
        return cmd

    def start(self) -> Self:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.conf.write_text("\n".join(self.lines) + "\n")
        env = dict(os.environ)
        if self.faketime is not None:
            env["FAKETIME_DONT_FAKE_MONOTONIC"] = "1"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(self.command(), stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        return self

    def holds_udp_port(self, port: int) -> bool:
        """True when this chronyd (its process session) has 127.0.0.1:``port`` open: not
        some other process that took the port first."""
        if self.proc is None:
            return False
        sockets = {f"socket:[{inode}]" for inode in _udp_socket_inodes(port)}
        if not sockets:
            return False
        for pid in _session_pids(self.proc.pid):
            with contextlib.suppress(OSError):
                for fd in os.listdir(f"/proc/{pid}/fd"):
                    with contextlib.suppress(OSError):
                        if os.readlink(f"/proc/{pid}/fd/{fd}") in sockets:
                            return True
        return False

    def wait_bound(self, port: int, refused: str) -> bool:
        """Wait (bounded) until this chronyd holds ``port``: False when its log says
        ``refused`` (the port was taken), True once it holds it."""
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if self.holds_udp_port(port):
                return True
            if refused in self.log_text():
                return False
            self.check_alive()
            time.sleep(0.02)
        log = self.log_text()
        self.stop()
        raise RuntimeError(f"{self.name} did not bind 127.0.0.1:{port} in "
                           f"{self.start_timeout_s} s:\n{log}")

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def check_alive(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise RuntimeError(f"{self.name} exited with {self.proc.returncode}:\n"
                               f"{self.log_text()}")

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(3.0)
        log, self._log = self._log, None
        if log is not None:
            log.close()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ChronyServer(Chronyd):
    """chronyd as an NTP server on ``127.0.0.1:port`` in ``local stratum`` mode.

    Without ``port``, a free port is picked, and another one when something else took it
    before chronyd could bind it (chronyd then logs that it could not open the NTP socket
    and exits): only a chronyd that holds its port is queried.
    """

    attempts = 5

    def __init__(self, workdir: Path, *, port: int | None = None, stratum: int = 8,
                 faketime: str | None = None, name: str = "server") -> None:
        self.fixed_port = port
        self.port = port or free_udp_port()
        self.stratum = stratum
        super().__init__(workdir, self._directives(), faketime=faketime, name=name)

    def _directives(self) -> list[str]:
        return [f"port {self.port}", "bindaddress 127.0.0.1", "allow 127.0.0.1",
                f"local stratum {self.stratum}", "cmdport 0", "bindcmdaddress /"]

    def start(self) -> Self:
        for _ in range(self.attempts):
            super().start()
            if self.wait_bound(self.port, f"Could not open NTP socket on 127.0.0.1:{self.port}"):
                self.wait_ready()
                return self
            log = self.log_text()
            self.stop()
            if self.fixed_port is not None:
                raise RuntimeError(f"port {self.port} is taken:\n{log}")
            self.port = free_udp_port()
            self.lines = [*self._directives(), *self.lines[-2:]]  # keep pidfile, driftfile
        raise RuntimeError(f"{self.attempts} free ports were taken before chronyd bound one")

    def wait_ready(self) -> None:
        """Poll with SNTP requests until a valid reply comes (bounded)."""
        deadline = time.monotonic() + self.start_timeout_s
        with UdpTransport("127.0.0.1", self.port) as tr:
            while time.monotonic() < deadline:
                self.check_alive()
                try:
                    req = sntp.build_request(time.time_ns())
                    data = tr.exchange(req, 0.2)
                    if data is not None:
                        sntp.parse_reply(data, request=req)
                        return
                except Exception:
                    time.sleep(0.1)
        log = self.log_text()
        self.stop()
        raise RuntimeError(f"chronyd server did not answer on port {self.port}:\n{log}")


class ChronyClient(Chronyd):
    """chronyd as a client of ``127.0.0.1:server_port`` with a UDP command port, so
    ``chronyc -h 127.0.0.1 -p cmdport`` reads its view. It never adjusts the clock (``-x``).

    Without ``cmdport``, a free port is picked, and another one when something else took it
    first (chronyd then runs without a command socket, and chronyc on that port would read
    someone else's chronyd): :meth:`start` returns once this chronyd holds it.
    """

    attempts = 5

    def __init__(self, workdir: Path, server_port: int, *, cmdport: int | None = None,
                 poll: int = -2, name: str = "client") -> None:
        self.fixed_cmdport = cmdport
        self.cmdport = cmdport or free_udp_port()
        self.server_port = server_port
        self.poll = poll
        super().__init__(workdir, self._directives(), name=name)

    def _directives(self) -> list[str]:
        return ["port 0", f"server 127.0.0.1 port {self.server_port} iburst minpoll "
                f"{self.poll} maxpoll {self.poll}", f"cmdport {self.cmdport}",
                "bindcmdaddress 127.0.0.1", "bindcmdaddress /"]

    def start(self) -> Self:
        for _ in range(self.attempts):
            super().start()
            if self.wait_bound(self.cmdport,
                               f"Could not open command socket on 127.0.0.1:{self.cmdport}"):
                return self
            log = self.log_text()
            self.stop()
            if self.fixed_cmdport is not None:
                raise RuntimeError(f"port {self.cmdport} is taken:\n{log}")
            self.cmdport = free_udp_port()
            self.lines = [*self._directives(), *self.lines[-2:]]  # keep pidfile, driftfile
        raise RuntimeError(f"{self.attempts} free ports were taken before chronyd bound one")

    def chronyc_args(self) -> dict[str, object]:
        return {"host": "127.0.0.1", "port": self.cmdport}

    def wait_synchronised(self, timeout_s: float = 20.0, min_samples_s: float = 0.0) -> None:
        """Poll ``chronyc tracking`` until the client has selected its server (bounded)."""
        from youbotloc.timesync.chrony import read_tracking
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.check_alive()
            tr = read_tracking(host="127.0.0.1", port=self.cmdport, timeout_s=2.0)
            if tr is not None and tr.ref_id not in ("00000000", "7F7F0101") and tr.stratum < 16:
                if min_samples_s:
                    time.sleep(min_samples_s)
                return
            time.sleep(0.25)
        log = self.log_text()
        self.stop()
        raise RuntimeError(f"chronyd client did not synchronise in {timeout_s} s:\n{log}")


@pytest.fixture
def chrony_stack() -> Iterator[contextlib.ExitStack]:
    """An ExitStack to enter :class:`Chronyd` objects into; all are stopped at teardown, even
    when the test fails."""
    with contextlib.ExitStack() as stack:
        yield stack
