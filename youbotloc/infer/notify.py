"""The systemd notify protocol (``sd_notify``), without libsystemd.

systemd passes ``NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract namespace) to a
``Type=notify`` service; the service sends newline-separated ``KEY=VALUE`` datagrams:
``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``. ``WATCHDOG_USEC`` (and
``WATCHDOG_PID``, when set, must be our pid) says the watchdog is on and its timeout.
Outside systemd every call is a no-op.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
from collections.abc import Iterator, Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends state changes to the service manager.

    Args:
        environ: the environment to read ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC`` from
            (default ``os.environ``).
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if addr.startswith("@"):
            self._addr = b"\0" + addr[1:].encode()
        elif addr.startswith("/"):
            self._addr = addr
        elif addr:
            log.warning("ignoring NOTIFY_SOCKET=%r: not a path or abstract socket", addr)
        self._sock: socket.socket | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_usec = 0
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_usec = int(usec)

    @property
    def enabled(self) -> bool:
        """True when running under a service manager that listens."""
        return self._addr is not None

    @property
    def watchdog_interval_ns(self) -> int:
        """How often to ping: half the watchdog timeout; 0 when the watchdog is off."""
        return self.watchdog_usec * 1000 // 2

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=VALUE`` lines (keys upper-cased); False if not sent."""
        if self._addr is None:
            return False
        msg = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(msg, self._addr)
        except OSError as err:
            log.warning("sd_notify %s failed: %s", msg[:40], err)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        if status is None:
            return self.notify(ready=1)
        return self.notify(ready=1, status=status)

    def status(self, text: str) -> bool:
        return self.notify(status=text)

    def watchdog(self) -> bool:
        return self.notify(watchdog=1)

    def stopping(self) -> bool:
        return self.notify(stopping=1)

    @contextlib.contextmanager
    def keepalive(self) -> Iterator[None]:
        """Ping the watchdog from a helper thread for the block: for start-up work that cannot
        ping itself (loading the model, building a TensorRT engine), which ``TimeoutStartSec``
        bounds instead. No-op when the watchdog is off."""
        interval = self.watchdog_interval_ns / 1e9
        if interval <= 0:
            yield
            return
        done = threading.Event()

        def loop() -> None:
            while not done.wait(interval):
                self.watchdog()
        t = threading.Thread(target=loop, name="sd-watchdog-startup", daemon=True)
        t.start()
        try:
            yield
        finally:
            done.set()
            t.join(1.0)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
