"""Hand-driven shim peers on 127.0.0.1 that speak the wire protocol byte for byte.

:class:`FakeShim` stands in for ``youbotloc shim`` (tests of the Jetson-side plugins): it
answers the handshake, then sends whatever datagrams a test asks for, including hostile ones.
:class:`FakeClient` stands in for the Jetson (tests of :class:`ShimServer`): it subscribes,
sends commands with chosen sequence numbers and records what comes back.
"""

from __future__ import annotations

import socket
import time
from typing import Any, Self

from youbotloc.drivers.shim import protocol as p


class _Peer:
    def __init__(self, key: bytes) -> None:
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)

    @property
    def address(self) -> tuple[str, int]:
        a = self.sock.getsockname()
        return str(a[0]), int(a[1])

    def recv(self, timeout_s: float = 2.0) -> tuple[bytes, Any] | None:
        self.sock.settimeout(timeout_s)
        try:
            return self.sock.recvfrom(4096)
        except TimeoutError:
            return None

    def recv_packet(self, timeout_s: float = 2.0, *, skip: tuple[int, ...] = ()
                    ) -> p.Packet | None:
        """The next datagram that decodes with the key (others are skipped), or None."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            got = self.recv(left)
            if got is None:
                return None
            try:
                pkt = p.decode_packet(self.key, got[0])
            except p.PacketError:
                continue
            if pkt.type not in skip:
                return pkt
        return None

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeShim(_Peer):
    """The youBot PC side, by hand: :meth:`accept` runs the handshake with one client."""

    def __init__(self, key: bytes = p.NO_KEY) -> None:
        super().__init__(key)
        self.client: Any = None
        self.session = 0
        self.seq = 0

    def accept(self, timeout_s: float = 3.0) -> None:
        """Answer a HELLO with a cookie, then wait for the HELLO that echoes it."""
        cookie = b"C" * p.COOKIE_SIZE
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = self.recv(deadline - time.monotonic())
            if got is None:
                break
            data, addr = got
            pkt = p.decode_packet(self.key, data)
            if pkt.type != p.PacketType.HELLO:
                continue
            have, _name = p.decode_hello(pkt)
            if have == cookie:
                self.client, self.session, self.seq = addr, pkt.session, 0
                return
            self.sock.sendto(p.encode_packet(self.key, p.PacketType.COOKIE, pkt.session,
                                             pkt.seq, 0, cookie), addr)
        raise AssertionError("no client completed the shim handshake")

    def send(self, ptype: int, payload: bytes, *, seq: int | None = None, t_ns: int = 0,
             key: bytes | None = None, session: int | None = None) -> bytes:
        """One datagram to the client in its session (next seq unless given)."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        data = p.encode_packet(self.key if key is None else key, ptype,
                               self.session if session is None else session, seq, t_ns, payload)
        self.sock.sendto(data, self.client)
        return data

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.client)


class FakeClient(_Peer):
    """The Jetson side, by hand, against a :class:`ShimServer` at ``server``."""

    def __init__(self, server: tuple[str, int], key: bytes = p.NO_KEY, name: str = "fake",
                 session: int = 0x1234) -> None:
        super().__init__(key)
        self.server = server
        self.name = name
        self.session = session
        self.seq = 0
        self.cookie: bytes | None = None

    def send(self, ptype: int, payload: bytes, *, seq: int | None = None) -> bytes:
        if seq is None:
            self.seq += 1
            seq = self.seq
        data = p.encode_packet(self.key, ptype, self.session, seq, 0, payload)
        self.sock.sendto(data, self.server)
        return data

    def hello(self) -> bytes:
        return self.send(p.PacketType.HELLO, p.encode_hello(self.name, self.cookie))

    def subscribe(self, timeout_s: float = 3.0) -> p.Packet:
        """Run the handshake; the first streamed packet."""
        self.hello()
        pkt = self.recv_packet(timeout_s)
        assert pkt is not None and pkt.type == p.PacketType.COOKIE, pkt
        self.cookie = pkt.payload
        self.session += 1
        self.seq = 0
        self.hello()
        first = self.recv_packet(timeout_s)
        assert first is not None and first.session == self.session, first
        return first
