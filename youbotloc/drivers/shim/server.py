"""The youBot PC side of the shim: read the base (and arm), stream to verified subscribers.

A client is streamed to only after the handshake: its HELLO must carry a valid tag (made with
the key) and echo the address cookie the shim sent back to it (see
:class:`~.protocol.CookieJar`). Every later packet of that subscription must carry its session
and a fresh sequence number (:class:`~.protocol.ReplayWindow`). Commands (TWIST, ARM_CMD) are
obeyed only with a key, only when allowed, and only from such a subscriber.
"""

from __future__ import annotations

import collections
import logging
import socket
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

from youbotloc.clock import Clock, Rate, interval_clock, s_to_ns
from youbotloc.drivers.shim.protocol import (
    COOKIE_SIZE,
    DEFAULT_PORT,
    KEYGEN_HINT,
    MAX_DATAGRAM,
    MAX_PAYLOAD,
    NO_KEY,
    SLOTS_FULL,
    CookieJar,
    Packet,
    PacketError,
    PacketType,
    ReplayWindow,
    decode_arm_cmd,
    decode_hello,
    decode_packet,
    decode_twist,
    encode_arm,
    encode_base,
    encode_packet,
    printable,
    version_of,
)
from youbotloc.errors import SafetyError, YoubotlocError
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.udp import UdpService

log = logging.getLogger(__name__)


@dataclass
class ServerStats:
    base_sent: int = 0
    arm_sent: int = 0
    read_errors: int = 0
    #: datagrams refused, all reasons together (see ``rejected``)
    bad: int = 0
    #: refused datagrams by reason: magic, version, short, length, mac, payload, session,
    #: replay, late, seq_jump, unknown_type, ...
    rejected: dict[str, int] = field(default_factory=dict)
    subscribers: int = 0
    #: cookies sent to HELLOs from addresses not yet verified
    cookies_sent: int = 0
    #: clients refused a slot because every slot was taken by a live subscriber
    refused_subscribers: int = 0
    evicted: int = 0
    commands: int = 0
    refused_commands: int = 0

    def count(self, reason: str) -> None:
        self.bad += 1
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


@dataclass
class _Peer:
    session: int
    name: str
    last_seen: float
    window: ReplayWindow = field(default_factory=ReplayWindow)
    tx_seq: int = 0
    last_status: float = float("-inf")


class ShimServer(UdpService):
    """Reads the base (and arm) and streams samples to subscribers (the youBot PC side).

    Args:
        base: an open-able base driver (any plugin but ``shim``), or None.
        arm: an arm driver, or None.
        clock: the clock samples are stamped on (the one the NTP server serves).
        key: the pre-shared key (:func:`~.protocol.load_key`); None: no authentication,
            which refuses ``allow_commands``.
        host, port: the address to bind (a configured LAN address; loopback by default).
        rate_hz: base read rate; arm_rate_hz: arm read rate.
        subscriber_timeout_s: forget a client not heard from for this long.
        allow_commands: obey TWIST / ARM_CMD packets from authenticated subscribers.
        max_subscribers: subscriber slots; when all are taken, a new client takes the slot of
            one silent for ``evict_after_s``, else it is refused (logged once per address).
    """

    poll_s: float | None = None  # non-blocking: the loop paces itself
    #: at most one STATUS reply per subscriber per this many seconds (refused commands)
    status_interval_s: ClassVar[float] = 1.0
    #: addresses remembered for "logged once" (refused slots, foreign versions), and ended
    #: sessions remembered so that a replayed HELLO cannot bring one back
    max_remembered: ClassVar[int] = 256
    #: datagrams handled per loop iteration at most: a flood cannot starve the stream
    max_per_poll: ClassVar[int] = 256

    def __init__(self, base: BaseDriver | None, arm: ArmDriver | None, *, clock: Clock,
                 key: bytes | None = None, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 rate_hz: float = 100.0, arm_rate_hz: float = 20.0,
                 subscriber_timeout_s: float = 3.0, allow_commands: bool = False,
                 max_subscribers: int = 8, evict_after_s: float = 1.0,
                 cookie_bucket_s: float = 30.0) -> None:
        if allow_commands and key is None:
            raise SafetyError(f"the shim obeys commands only with a key: {KEYGEN_HINT}")
        super().__init__(host, port, what="shim")
        self.base = base
        self.arm = arm
        self.clock = clock
        self.key = key if key is not None else NO_KEY
        self.authenticated = key is not None
        self.rate_hz = rate_hz
        self.arm_rate_hz = arm_rate_hz
        self.subscriber_timeout_s = subscriber_timeout_s
        self.allow_commands = allow_commands
        self.max_subscribers = max_subscribers
        self.evict_after_s = evict_after_s
        self.stats = ServerStats()
        self.cookies = CookieJar(bucket_s=cookie_bucket_s)
        self._subs: dict[Any, _Peer] = {}
        self._told: collections.OrderedDict[tuple[str, Any], None] = collections.OrderedDict()
        self._ended: collections.OrderedDict[tuple[Any, int], None] = collections.OrderedDict()
        self._error: BaseException | None = None
        # pace on a monotonic clock: the stamp clock (realtime) may be stepped by NTP
        self._pace: Clock = interval_clock(clock)

    def start(self) -> ShimServer:
        """Bind and start the loop thread; :class:`DeviceIOError` if the address is taken."""
        super().start()
        log.info("shim streaming on %s:%d (base %s, arm %s, %s)", *self.address,
                 type(self.base).__name__ if self.base else "none",
                 type(self.arm).__name__ if self.arm else "none",
                 "authenticated" if self.authenticated else "NO KEY: not authenticated")
        return self

    def _before_close(self, sock: socket.socket) -> None:
        for addr in list(self._subs):
            self._send(addr, PacketType.BYE, b"")

    # -- sending ----------------------------------------------------------------------------

    def _sendto(self, data: bytes, addr: Any) -> None:
        assert self._sock is not None
        try:
            self._sock.sendto(data, addr)
        except OSError as err:  # a client that went away: it will be forgotten
            log.debug("shim send to %s: %s", addr, err)

    def _send(self, addr: Any, ptype: int, payload: bytes, t_ns: int | None = None) -> None:
        peer = self._subs.get(addr)
        if peer is None:
            return  # nothing but a cookie ever goes to an address that is not subscribed
        peer.tx_seq += 1
        self._sendto(encode_packet(self.key, ptype, peer.session, peer.tx_seq,
                                   self.clock.now_ns() if t_ns is None else t_ns, payload), addr)

    def _broadcast(self, ptype: int, payload: bytes, t_ns: int) -> int:
        for addr in list(self._subs):
            self._send(addr, ptype, payload, t_ns)
        return len(self._subs)

    def _status(self, text: str) -> None:
        self._broadcast(PacketType.STATUS, text.encode("utf-8")[:MAX_PAYLOAD],
                        self.clock.now_ns())

    def _reply_status(self, addr: Any, text: str, now: float) -> None:
        """A STATUS to one subscriber, at most once per ``status_interval_s``."""
        peer = self._subs.get(addr)
        if peer is None or now - peer.last_status < self.status_interval_s:
            return
        peer.last_status = now
        self._send(addr, PacketType.STATUS, text.encode("utf-8")[:MAX_PAYLOAD])

    def _once(self, what: str, addr: Any) -> bool:
        """True the first time ``what`` happens for ``addr`` (bounded memory)."""
        return _remember(self._told, (what, addr), self.max_remembered)

    def _drop(self, addr: Any) -> None:
        """Forget a subscriber; its session can never subscribe again."""
        peer = self._subs.pop(addr, None)
        if peer is not None:
            _remember(self._ended, (addr, peer.session), self.max_remembered)

    # -- receiving --------------------------------------------------------------------------

    def _poll(self) -> None:
        assert self._sock is not None
        now = time.monotonic()
        for _ in range(self.max_per_poll):
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self._datagram(data, addr, now)
        for addr, peer in list(self._subs.items()):
            if now - peer.last_seen > self.subscriber_timeout_s:
                log.info("shim: client %s went silent, forgetting it", _where(addr))
                self._drop(addr)
        self.stats.subscribers = len(self._subs)

    def _datagram(self, data: bytes, addr: Any, now: float) -> None:
        try:
            pkt = decode_packet(self.key, data)
        except PacketError as err:
            self.stats.count(err.reason)
            if err.reason == "version" and self._once("version", addr):
                log.warning("shim: client %s speaks protocol version %s, this shim speaks "
                            "a newer one: install the same youbotloc on both machines",
                            _where(addr), version_of(data))
            log.debug("shim: dropped a packet from %s: %s", _where(addr), err)
            return
        try:
            if pkt.type == PacketType.HELLO:
                self._hello(pkt, addr, len(data), now)
                return
            peer = self._subs.get(addr)
            if peer is None or peer.session != pkt.session:
                raise PacketError("session", "not from a subscribed session")
            ordered = pkt.type in (PacketType.TWIST, PacketType.ARM_CMD)
            reason = peer.window.check(pkt.seq, ordered=ordered)
            if reason:
                raise PacketError(reason, f"sequence number {pkt.seq}: {reason}")
            if pkt.type not in (PacketType.BYE, PacketType.TWIST, PacketType.ARM_CMD):
                raise PacketError("unknown_type", f"unexpected type {pkt.type}")
            peer.window.accept(pkt.seq)
            peer.last_seen = now
            if pkt.type == PacketType.BYE:
                log.info("shim: client %s (%s) said goodbye", _where(addr), peer.name)
                self._drop(addr)
            else:
                self._command(pkt, addr, now)
        except PacketError as err:
            self.stats.count(err.reason)
            if pkt.type in (PacketType.TWIST, PacketType.ARM_CMD):
                self.stats.refused_commands += 1
            log.debug("shim: dropped a packet from %s: %s", _where(addr), err)

    def _hello(self, pkt: Packet, addr: Any, size: int, now: float) -> None:
        cookie, name = decode_hello(pkt)
        peer = self._subs.get(addr)
        if peer is not None and peer.session == pkt.session:
            reason = peer.window.check(pkt.seq)
            if reason:
                raise PacketError(reason, f"HELLO sequence number {pkt.seq}: {reason}")
            peer.window.accept(pkt.seq)
            peer.last_seen = now
            return
        if not self.cookies.check(addr, cookie):
            # one reply, never larger than the request, to prove the address is real
            reply = encode_packet(self.key, PacketType.COOKIE, pkt.session, pkt.seq,
                                  self.clock.now_ns(), self.cookies.make(addr))
            if len(reply) <= size:
                self.stats.cookies_sent += 1
                self._sendto(reply, addr)
            return
        if (addr, pkt.session) in self._ended:
            raise PacketError("replay", f"HELLO of session {pkt.session:#x}, which has ended")
        if peer is None and not self._free_slot(addr, now):
            # say why, in the client's session: an authenticated client from a proven address,
            # one reply per HELLO and never larger than it (the text fits in a bare cookie)
            reply = encode_packet(self.key, PacketType.STATUS, pkt.session, pkt.seq,
                                  self.clock.now_ns(),
                                  f"{SLOTS_FULL}{self.max_subscribers}".encode()[:COOKIE_SIZE])
            if len(reply) <= size:
                self._sendto(reply, addr)
            return
        new = _Peer(pkt.session, name, now)
        reason = new.window.check(pkt.seq)
        if reason:
            raise PacketError(reason, f"HELLO sequence number {pkt.seq}: {reason}")
        new.window.accept(pkt.seq)
        if peer is not None:
            log.info("shim: client %s (%s) subscribed again (new session)", _where(addr), name)
            self._drop(addr)
        else:
            log.info("shim: client %s subscribed (%s)", _where(addr), name)
        self._subs[addr] = new
        self.stats.subscribers = len(self._subs)

    def _free_slot(self, addr: Any, now: float) -> bool:
        if len(self._subs) < self.max_subscribers:
            return True
        stalest = min(self._subs, key=lambda a: self._subs[a].last_seen)
        if now - self._subs[stalest].last_seen >= self.evict_after_s:
            log.info("shim: subscriber slots full (%d): dropping %s, silent for %.1f s, for %s",
                     self.max_subscribers, _where(stalest),
                     now - self._subs[stalest].last_seen, _where(addr))
            self._drop(stalest)
            self.stats.evicted += 1
            return True
        self.stats.refused_subscribers += 1
        if self._once("slots", addr):
            log.warning("shim: subscriber slots full (%d live clients): refusing %s (logged "
                        "once per address)", self.max_subscribers, _where(addr))
        return False

    def _command(self, pkt: Packet, addr: Any, now: float) -> None:
        if not self.allow_commands or not self.authenticated:
            self.stats.refused_commands += 1
            self._reply_status(addr, "commands are disabled on this shim (start it with a key "
                                     "and --allow-commands)", now)
            return
        try:
            if pkt.type == PacketType.TWIST:
                if self.base is None:
                    raise SafetyError("this shim has no base")
                self.base.set_velocity(*decode_twist(pkt))
            else:
                if self.arm is None:
                    raise SafetyError("this shim has no arm")
                self.arm.command_positions(decode_arm_cmd(pkt))
            self.stats.commands += 1
        except PacketError:
            raise
        except (YoubotlocError, NotImplementedError) as err:
            self.stats.refused_commands += 1
            self._reply_status(addr, f"command refused: {err}", now)

    # -- loop -------------------------------------------------------------------------------

    def _serve(self) -> None:
        rate = Rate(self._pace, self.rate_hz)
        arm_period = s_to_ns(1.0 / self.arm_rate_hz)
        next_arm = self._pace.now_ns()
        backoff_until = 0.0
        try:
            while not self._stop.is_set():
                self._poll()
                if time.monotonic() >= backoff_until:
                    try:
                        if self.base is not None:
                            s = self.base.read()
                            self._broadcast(PacketType.BASE, encode_base(s), s.t_ns)
                            self.stats.base_sent += 1
                        if self.arm is not None and self._pace.now_ns() >= next_arm:
                            next_arm = max(next_arm + arm_period, self._pace.now_ns())
                            j = self.arm.read()
                            self._broadcast(PacketType.ARM, encode_arm(j), j.t_ns)
                            self.stats.arm_sent += 1
                    except YoubotlocError as err:
                        self.stats.read_errors += 1
                        log.warning("shim: read failed: %s", err)
                        self._status(f"read failed: {err}")
                        backoff_until = time.monotonic() + 0.2
                rate.sleep()
        except BaseException as err:  # surfaced by the CLI
            self._error = err
            log.error("shim loop stopped: %s", err)

    @property
    def error(self) -> BaseException | None:
        """What ended the loop, if anything but :meth:`stop`."""
        return self._error


def _remember(seen: collections.OrderedDict[Any, None], key: Any, limit: int) -> bool:
    """Add ``key`` to the bounded ``seen`` (oldest out first); True if it was not there."""
    if key in seen:
        return False
    seen[key] = None
    while len(seen) > limit:
        seen.popitem(last=False)
    return True


def _where(addr: Any) -> str:
    try:
        return f"{addr[0]}:{addr[1]}"
    except (TypeError, IndexError):
        return printable(str(addr), 80)



