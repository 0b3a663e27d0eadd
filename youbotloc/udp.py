"""The one UDP service plumbing: bind, a serving thread, stop, the bound address.

The shim and the NTP responder speak different protocols over it; each subclass implements
:meth:`UdpService._serve` (its loop, which returns once :attr:`_stop` is set).
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import TypeVar

from youbotloc.errors import DeviceIOError

log = logging.getLogger(__name__)

S = TypeVar("S", bound="UdpService")


def udp_socket(host: str) -> socket.socket:
    """An unbound UDP socket of the family ``host`` needs (IPv6 for an address with ``:``)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.socket(family, socket.SOCK_DGRAM)


def is_loopback(host: str) -> bool:
    """True for an address that only this machine can reach."""
    return host in ("localhost", "::1") or host.startswith("127.")


class UdpService:
    """A bound UDP socket served by one thread.

    Args:
        host, port: where to bind (port 0 picks a free one: see :attr:`address`).
        what: the service's name in errors and the thread's name.
    """

    #: socket timeout of the serving loop, seconds (None: non-blocking)
    poll_s: float | None = 0.2

    def __init__(self, host: str, port: int, *, what: str) -> None:
        self.host = host
        self.port = int(port)
        self.what = what
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` actually bound (after :meth:`start`)."""
        if self._sock is None:
            return self.host, self.port
        a = self._sock.getsockname()
        return str(a[0]), int(a[1])

    def start(self: S) -> S:
        """Bind and start serving.

        Raises:
            DeviceIOError: the address cannot be bound (in use, no permission below 1024).
        """
        if self._thread is not None:
            raise RuntimeError(f"{self.what} already started")
        sock = udp_socket(self.host)
        try:
            sock.bind((self.host, self.port))
        except (OSError, OverflowError) as err:
            sock.close()
            hint = " (ports below 1024 need root or CAP_NET_BIND_SERVICE)" \
                if 0 < self.port < 1024 else ""
            reason = getattr(err, "strerror", None) or err
            raise DeviceIOError(f"{self.what} cannot bind {self.host}:{self.port}: "
                                f"{reason}{hint}") from err
        if self.poll_s is None:
            sock.setblocking(False)
        else:
            sock.settimeout(self.poll_s)
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=self.what, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (:meth:`_before_close` runs while the socket is still open), then
        close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._sock is not None:
            self._before_close(self._sock)
            self._sock.close()
            self._sock = None

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the serving loop ends or ``timeout_s`` passes."""
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self: S) -> S:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _before_close(self, sock: socket.socket) -> None:
        """Last words on the socket (a BYE to subscribers) before it closes."""

    def _serve(self) -> None:
        raise NotImplementedError
