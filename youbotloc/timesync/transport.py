"""Moving NTP packets: the :class:`Transport` protocol, UDP, and the configured choice."""

from __future__ import annotations

import logging
import select
import socket
import time
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from youbotloc import types
from youbotloc.errors import TimeSyncError
from youbotloc.timesync.errors import NoReplyError
from youbotloc.timesync.sntp import NTP_PORT

if TYPE_CHECKING:
    from youbotloc.config import TimesyncConfig
    from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)

SIM_WORLD_KEY = "sim.world"


@runtime_checkable
class Transport(Protocol):
    """Anything that sends one NTP request and returns the reply (or ``None`` on timeout)."""

    def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
        """Send ``request``; the reply's bytes, or ``None`` if none came in ``timeout_s``."""


def parse_hostport(text: str, default_port: int = NTP_PORT) -> tuple[str, int]:
    """``HOST``, ``HOST:PORT``, ``[V6]:PORT`` or a bare IPv6 address to ``(host, port)``
    (:func:`youbotloc.types.parse_hostport`).

    Raises:
        TimeSyncError: empty host or a bad port.
    """
    try:
        return types.parse_hostport(text, default_port=default_port)
    except ValueError as err:
        raise TimeSyncError(f"bad NTP server address {text!r}: {err}") from None


class UdpTransport:
    """NTP over UDP to ``host:port`` (a connected socket: replies from elsewhere are dropped).

    Stale replies left over from an earlier timed-out request are drained before each send.

    Args:
        host: name or address of the server.
        port: its UDP port (123 by default; chrony's ``port`` directive).
    """

    def __init__(self, host: str, port: int = NTP_PORT) -> None:
        self.host = host
        self.port = int(port)
        self.name = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        self._sock: socket.socket | None = None

    def _socket(self) -> socket.socket:
        if self._sock is None:
            try:
                infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
            except socket.gaierror as err:
                raise TimeSyncError(f"cannot resolve NTP server {self.host!r}: {err}") from err
            family, type_, proto, _, addr = infos[0]
            sock = socket.socket(family, type_, proto)
            try:
                sock.connect(addr)
            except OSError as err:
                sock.close()
                raise TimeSyncError(f"cannot reach NTP server {self.name}: {err}") from err
            sock.setblocking(False)
            self._sock = sock
        return self._sock

    def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
        sock = self._socket()
        while True:  # drain stale datagrams
            try:
                sock.recv(2048)
            except (BlockingIOError, ConnectionRefusedError):
                break
        try:
            sock.send(request)
        except OSError as err:
            raise TimeSyncError(f"cannot send to NTP server {self.name}: {err}") from err
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([sock], [], [], remaining)
            if not ready:
                return None
            try:
                return sock.recv(2048)
            except BlockingIOError:
                continue
            except ConnectionRefusedError:
                raise NoReplyError(f"no NTP server listens on {self.name} "
                                   "(connection refused)") from None

    def close(self) -> None:
        """Close the socket (reopened on the next exchange)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> UdpTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_transport(cfg: TimesyncConfig, ctx: DeviceContext) -> Transport | None:
    """The transport ``cfg.remote`` names.

    ``sim``: the simulated world's (``ctx.peek("sim.world").ntp_transport()``); ``none``:
    ``None`` (remote stamps are on the host clock already); otherwise ``HOST[:PORT]`` over UDP.

    Raises:
        TimeSyncError: ``sim`` without a simulated world in ``ctx``, or a bad address.
    """
    remote = cfg.remote.strip()
    if remote.lower() == "none":
        return None
    if remote.lower() == "sim":
        world = ctx.peek(SIM_WORLD_KEY)
        if world is None or not hasattr(world, "ntp_transport"):
            raise TimeSyncError(
                "timesync.remote is 'sim' but this set-up has no simulated youBot PC (base/arm "
                "are not 'sim'); set timesync.remote to HOST[:PORT] or 'none'")
        transport: Transport = world.ntp_transport()
        if not hasattr(transport, "name"):
            try:
                transport.name = "sim"  # type: ignore[attr-defined]
            except AttributeError:
                pass
        return transport
    host, port = parse_hostport(remote)
    return UdpTransport(host, port)
