"""A fake systemd service manager end of ``NOTIFY_SOCKET``: a Unix datagram socket that
records every ``sd_notify`` message the service sends."""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path


class NotifySocket:
    """Listens on ``path`` (or an abstract name when ``abstract`` is true).

    ``env`` is what systemd would put in the service's environment; ``messages`` every
    datagram received as ``(monotonic_s, {KEY: VALUE})``.
    """

    def __init__(self, path: Path | None = None, *, abstract: str | None = None,
                 watchdog_usec: int = 0) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract is not None:
            self.sock.bind(b"\0" + abstract.encode())
            addr = "@" + abstract
        else:
            assert path is not None
            self.sock.bind(str(path))
            addr = str(path)
        self.sock.settimeout(0.05)
        self.env = {"NOTIFY_SOCKET": addr}
        if watchdog_usec:
            self.env["WATCHDOG_USEC"] = str(watchdog_usec)
            self.env["WATCHDOG_PID"] = str(os.getpid())
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            with self._lock:
                self.messages.append((time.monotonic(), fields))

    def with_key(self, key: str) -> list[tuple[float, dict[str, str]]]:
        with self._lock:
            return [m for m in self.messages if key in m[1]]

    def wait_for(self, key: str, timeout: float = 5.0) -> dict[str, str] | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = self.with_key(key)
            if got:
                return got[0][1]
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
