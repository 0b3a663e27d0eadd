"""The Jetson side of the shim: the ``shim`` base and arm plugins and the link they share.

The link says HELLO every ``hello_interval_s``. The first answer is a COOKIE (the shim
checking that this address is real); the link then starts a new session (a random 64-bit id
and sequence numbers from 1) and says HELLO with the cookie, and the shim streams. Every
datagram must carry a valid tag, the current session and a fresh sequence number; anything
else is counted in ``stats.rejected`` by reason and dropped, never fatal. After a link drop or
a BYE the link begins a new session, so a restarted shim is followed at once.
"""

from __future__ import annotations

import collections
import logging
import math
import secrets
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from youbotloc.config import Config as Setup
from youbotloc.config import PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers.doctor import same_link_as_base
from youbotloc.drivers.shim.protocol import (
    ARM_JOINTS,
    DEFAULT_PORT,
    MAX_DATAGRAM,
    MAX_TEXT,
    NO_KEY,
    SLOTS_FULL,
    PacketError,
    PacketType,
    ReplayWindow,
    decode_arm,
    decode_base,
    decode_packet,
    encode_arm_cmd,
    encode_hello,
    encode_packet,
    encode_twist,
    load_key,
    printable,
)
from youbotloc.errors import DeviceIOError, DeviceTimeoutError, SafetyError, YoubotlocError
from youbotloc.interfaces import ArmDriver, BaseDriver, Device
from youbotloc.registry import DeviceContext, create
from youbotloc.types import BaseSample, JointState

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShimConfig:
    """Params of the ``shim`` base and arm plugins (the Jetson side)."""

    host: str = field(default="127.0.0.1", metadata={"min_len": 1})
    port: int = field(default=DEFAULT_PORT, metadata={"min": 1, "max": 65535})
    #: the pre-shared key file (``youbotloc shim keygen``), the same as the shim's; empty:
    #: no authentication (only with a shim that has no key either)
    key: str = ""
    hello_interval_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 60.0})
    #: read() raises DeviceTimeoutError after this long without a new sample
    read_timeout_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 600.0})
    #: no packet for this long counts as a link drop (recorded in ``stats.gaps``)
    gap_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})
    #: samples kept for read() before the oldest are dropped
    queue: int = field(default=512, metadata={"min": 1, "max": 100_000})
    #: ``latest``: read() returns the newest sample not yet returned (older ones are counted
    #: in ``stats.skipped``), like a local driver polled at its own rate; ``queue``: every
    #: sample in order (the caller must read at least as fast as the shim streams)
    mode: Literal["latest", "queue"] = "latest"


@dataclass
class LinkStats:
    received: int = 0
    #: datagrams refused, all reasons together (see ``rejected``)
    bad: int = 0
    #: refused datagrams by reason: magic, version, short, length, mac (wrong key or
    #: forged), session, replay, late, seq_jump, payload, arm_joints, nonfinite, absurd, ...
    rejected: dict[str, int] = field(default_factory=dict)
    lost: int = 0  # sequence gaps
    dropped: int = 0  # queue overflow
    skipped: int = 0  # older samples passed over by read() in ``latest`` mode
    drops: int = 0  # link drops
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (last before, first after), ns
    #: sessions begun (at open, after a cookie, a link drop or a BYE)
    sessions: int = 0
    last_status: str = ""
    #: STATUS messages not logged (at most one line per ``status_log_s``)
    status_suppressed: int = 0
    #: the last refusal, as one line
    last_reject: str = ""

    def count(self, err: PacketError) -> None:
        self.bad += 1
        self.rejected[err.reason] = self.rejected.get(err.reason, 0) + 1
        self.last_reject = printable(str(err))

    def as_dict(self) -> dict[str, Any]:
        """Plain data (session metadata, status)."""
        return {k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
                for k, v in vars(self).items()}


class ShimLink:
    """The Jetson end of the link, shared by the ``shim`` base and arm plugins of one context.

    Raises:
        ConfigError: ``config.key`` names a missing, unsafe or malformed key file.
    """

    recv_poll_s: ClassVar[float] = 0.05
    #: at most one STATUS log line per this many seconds
    status_log_s: ClassVar[float] = 5.0
    name: ClassVar[str] = "youbotloc"

    def __init__(self, config: ShimConfig) -> None:
        self.config = config
        self.key = load_key(config.key) if config.key else NO_KEY
        self.stats = LinkStats()
        self._cond = threading.Condition()
        self._queues: dict[int, collections.deque[Any]] = {
            PacketType.BASE: collections.deque(), PacketType.ARM: collections.deque()}
        self._last_rx = 0.0
        self._last_t_ns: dict[int, int] = {}
        self._down = True
        self._users = 0
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tx_lock = threading.Lock()
        self._cookie: bytes | None = None
        self._hellos: collections.deque[int] = collections.deque(maxlen=8)
        self._next_status_log = 0.0
        self._new_session()

    @property
    def where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _new_session(self) -> None:
        with self._tx_lock:
            self.session = secrets.randbits(64) or 1
            self._tx_seq = 0
            self._hellos.clear()
        self._window = ReplayWindow()
        self.stats.sessions += 1

    def open(self) -> None:
        with self._cond:
            self._users += 1
            if self._sock is not None:
                return
            try:
                infos = socket.getaddrinfo(self.config.host, self.config.port,
                                           type=socket.SOCK_DGRAM)
                family, _, _, _, addr = infos[0]
                sock = socket.socket(family, socket.SOCK_DGRAM)
                sock.connect(addr)
            except OSError as err:
                self._users -= 1
                raise DeviceIOError(f"shim {self.where}: {err}") from err
            sock.settimeout(self.recv_poll_s)
            self._sock = sock
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="shim-link", daemon=True)
            self._thread.start()

    def close(self) -> None:
        with self._cond:
            self._users -= 1
            if self._users > 0 or self._sock is None:
                return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._sock is not None:
            try:
                self.send(PacketType.BYE, b"")
            except DeviceIOError:
                pass
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def send(self, ptype: int, payload: bytes) -> None:
        """Send one packet to the shim in the current session (commands, HELLO, BYE)."""
        sock = self._sock
        if sock is None:
            raise DeviceIOError(f"shim link to {self.where} is not open")
        with self._tx_lock:
            self._tx_seq += 1
            seq = self._tx_seq
            if ptype == PacketType.HELLO:
                self._hellos.append(seq)
            data = encode_packet(self.key, ptype, self.session, seq, 0, payload)
        try:
            sock.send(data)
        except OSError as err:
            raise DeviceIOError(f"shim {self.where}: {err}") from err

    def _hello(self) -> None:
        try:
            self.send(PacketType.HELLO, encode_hello(self.name, self._cookie))
        except DeviceIOError as err:  # shim not up yet (ICMP refused): keep trying
            log.debug("shim hello to %s: %s", self.where, err)

    def _run(self) -> None:
        next_hello = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hello:
                self._hello()
                next_hello = now + self.config.hello_interval_s
            if not self._down and now - self._last_rx > self.config.gap_s:
                self._down = True
                self.stats.drops += 1
                self._new_session()  # the shim may have forgotten us: subscribe afresh
                log.warning("shim link to %s lost (no packet for %.1f s)", self.where,
                            self.config.gap_s)
            try:
                assert self._sock is not None
                data = self._sock.recv(MAX_DATAGRAM + 1)
            except TimeoutError:
                continue
            except OSError:  # ConnectionRefused from a previous send: shim down
                time.sleep(self.recv_poll_s)
                continue
            if self._receive(data):
                next_hello = 0.0  # a new session: say hello with the cookie now

    def _receive(self, data: bytes) -> bool:
        """Handle one datagram; True when it began a new session."""
        try:
            pkt = decode_packet(self.key, data)
            if pkt.type == PacketType.COOKIE:
                if pkt.session != self.session or pkt.seq not in self._hellos:
                    # the answer to an earlier HELLO (two were in flight), or a replay of
                    # one: harmless, the session it names is over
                    log.debug("shim %s: a stale COOKIE ignored", self.where)
                    return False
                self._cookie = pkt.payload
                self._new_session()
                log.debug("shim %s: address cookie received, subscribing", self.where)
                return True
            if pkt.session != self.session:
                raise PacketError("session", f"shim packet: session {pkt.session:#x} is not "
                                             f"ours")
            reason = self._window.check(pkt.seq, ordered=pkt.type != PacketType.BYE)
            if reason:
                raise PacketError(reason, f"shim packet: sequence number {pkt.seq}: {reason}")
            item: Any = None
            if pkt.type == PacketType.BASE:
                item = decode_base(pkt)
            elif pkt.type == PacketType.ARM:
                item = decode_arm(pkt, joints=ARM_JOINTS)
            elif pkt.type == PacketType.STATUS:
                self._status(printable(pkt.payload, MAX_TEXT))
            elif pkt.type == PacketType.BYE:
                log.info("shim %s said goodbye", self.where)
                self._new_session()
                self._cookie = None
                return False
            else:
                raise PacketError("unknown_type", f"shim packet: unexpected type {pkt.type}")
        except PacketError as err:
            with self._cond:
                self.stats.count(err)
            log.debug("shim: dropped a packet: %s", err)
            return False
        now = time.monotonic()
        with self._cond:
            self.stats.received += 1
            self.stats.lost = max(0, self.stats.lost + self._window.accept(pkt.seq))
            self._last_rx = now
            if item is None:
                return False
            if self._down:
                if self._last_t_ns:
                    self.stats.gaps.append((max(self._last_t_ns.values()), pkt.t_ns))
                    log.info("shim link to %s back", self.where)
                self._down = False
            self._last_t_ns[pkt.type] = pkt.t_ns
            q = self._queues[pkt.type]
            if len(q) >= self.config.queue:
                q.popleft()
                self.stats.dropped += 1
            q.append(item)
            self._cond.notify_all()
        return False

    def _status(self, text: str) -> None:
        self.stats.last_status = text
        now = time.monotonic()
        if now < self._next_status_log:
            self.stats.status_suppressed += 1
            return
        self._next_status_log = now + self.status_log_s
        more = (f" ({self.stats.status_suppressed} more not logged)"
                if self.stats.status_suppressed else "")
        self.stats.status_suppressed = 0
        log.warning("shim %s: %s%s", self.where, text, more)

    def reset_sequence(self) -> None:
        """Begin a new session (the shim is asked to subscribe this link afresh)."""
        self._new_session()

    def _why_silent(self) -> str:
        st = self.stats
        if st.last_status.startswith(SLOTS_FULL):
            return (f"; the shim refused this client: its {st.last_status[len(SLOTS_FULL):]} "
                    "subscriber slots are taken by live clients (stop one, or raise "
                    "shim.max_subscribers on the youBot PC); the key is right")
        if st.received and self._down:  # it streamed, then went quiet: not a set-up problem
            return (f"; the link went silent {time.monotonic() - self._last_rx:.1f} s ago "
                    "(a network outage, or the shim stopped); it subscribes again by itself")
        if st.last_status:
            return f"; shim says: {st.last_status}"
        if st.rejected.get("version"):
            return f"; {st.last_reject}"
        if st.rejected.get("mac"):
            return (f"; {st.rejected['mac']} packet(s) failed authentication: give both sides "
                    f"the same key file (base/arm params 'key', the shim's 'shim.key')")
        if st.bad:
            return f"; {st.bad} packet(s) refused, last: {st.last_reject}"
        return (" (is 'youbotloc shim' running on the youBot PC, bound to this address and "
                "given the same key file? A shim drops datagrams made with another key "
                "without a word)")

    def probe(self, timeout_s: float = 1.0) -> str:
        """Open the link, wait for the first authenticated datagram and close again (doctor).

        Returns a one-line description; raises :class:`DeviceTimeoutError` saying why none
        came (wrong key, other protocol version, shim not running).
        """
        self.open()
        try:
            deadline = time.monotonic() + timeout_s
            with self._cond:
                while not self._last_t_ns:  # a sample, not just a STATUS saying why not
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        raise DeviceTimeoutError(f"no packet from shim {self.where} within "
                                                 f"{timeout_s:.1f} s{self._why_silent()}")
                    self._cond.wait(min(remaining, 0.05))
            auth = "authenticated" if self.key is not NO_KEY else "no key: not authenticated"
            return f"streaming ({auth})"
        finally:
            self.close()

    def take(self, ptype: int, timeout_s: float, what: str, latest: bool = False) -> Any:
        """The oldest (``latest``: newest) queued sample of ``ptype``, waiting up to
        ``timeout_s`` (real time) for one."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            q = self._queues[ptype]
            while not q:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeoutError(f"no {what} sample from shim {self.where} for "
                                             f"{timeout_s:.1f} s{self._why_silent()}")
                self._cond.wait(remaining)
            if latest:
                item = q.pop()
                self.stats.skipped += len(q)
                q.clear()
                return item
            return q.popleft()


def _link(ctx: DeviceContext, config: ShimConfig) -> ShimLink:
    link: ShimLink = ctx.shared(f"shim:{config.host}:{config.port}", lambda: ShimLink(config))
    return link


class _ShimDevice(Device):
    """What the shim base and arm share: one use of the context's :class:`ShimLink`."""

    def __init__(self, config: ShimConfig, ctx: DeviceContext) -> None:
        self.config = config
        self.link = _link(ctx, config)
        self._open = False

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return shim_link_checks(kind, spec, cfg)

    def open(self) -> None:
        if not self._open:
            self.link.open()
            self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            self.link.close()

    def _take(self, ptype: int, what: str) -> Any:
        """The next ``ptype`` sample as ``config.mode`` picks it, within ``read_timeout_s``."""
        return self.link.take(ptype, self.config.read_timeout_s, what,
                              self.config.mode == "latest")

    @property
    def stats(self) -> LinkStats:
        """The link's counters (shared by the base and arm of one context)."""
        return self.link.stats

    def describe(self) -> dict[str, Any]:
        return {"plugin": type(self).__name__, "shim": self.link.where,
                "authenticated": self.link.key is not NO_KEY,
                "stats": self.link.stats.as_dict()}


class ShimBase(_ShimDevice, BaseDriver):
    """``shim`` base: samples from ``youbotloc shim`` on the youBot PC (stamped ``remote``).

    ``read()`` returns the newest sample not yet returned (``mode: queue``: every sample in
    order), waiting up to ``read_timeout_s`` for one. ``set_velocity`` forwards a twist (the
    shim must have the key and allow commands).
    """

    Config = ShimConfig

    def read(self) -> BaseSample:
        sample: BaseSample = self._take(PacketType.BASE, "base")
        return sample

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        if not all(math.isfinite(v) for v in (vx, vy, wz)):
            raise SafetyError(f"base velocity must be finite, got ({vx}, {vy}, {wz})")
        self.link.send(PacketType.TWIST, encode_twist(vx, vy, wz))

    def stop(self) -> None:
        if self._open:
            self.link.send(PacketType.TWIST, encode_twist(0.0, 0.0, 0.0))


class ShimArm(_ShimDevice, ArmDriver):
    """``shim`` arm: joint states from ``youbotloc shim``; commands are forwarded."""

    Config = ShimConfig

    def read(self) -> JointState:
        state: JointState = self._take(PacketType.ARM, "arm")
        return state

    def command_positions(self, q: Sequence[float]) -> None:
        q = tuple(float(v) for v in q)
        if len(q) != self.joint_count or not all(math.isfinite(v) for v in q):
            raise SafetyError(f"arm command needs {self.joint_count} finite angles, got {q}")
        self.link.send(PacketType.ARM_CMD, encode_arm_cmd(q))


def shim_link_checks(kind: str, spec: PluginSpec, cfg: Setup, *,
                     timeout_s: float = 1.0) -> list[Check]:
    """``youbotloc doctor`` for a shim section: the shim on the youBot PC answers a HELLO with
    this key (nothing is streamed)."""
    if same_link_as_base(kind, spec, cfg):
        return []
    return [_shim_check(kind, spec, timeout_s)]


def _shim_check(kind: str, spec: PluginSpec, timeout_s: float) -> Check:
    host = str(spec.params.get("host", "127.0.0.1"))
    port = spec.params.get("port", DEFAULT_PORT)
    name = f"{kind} shim at {host}:{port}"
    try:
        dev = create(kind, spec, DeviceContext())
        return Check(name, "ok", dev.link.probe(timeout_s))
    except YoubotlocError as err:
        return Check(name, "fail", str(err),
                     "start 'youbotloc shim --bind <youBot PC address> --key PATH' on the youBot "
                     "PC with the same key file as the 'key' param here, and check the firewall "
                     f"for UDP port {port}")
