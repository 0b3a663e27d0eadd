"""The remote shim: base/arm samples from the youBot PC to the Jetson over UDP.

The base (and arm) are wired to the youBot's own PC; ``youbotloc shim`` runs there
(:class:`ShimServer`), reads them with any base/arm plugin and streams stamped samples to every
subscriber. On the Jetson the ``shim`` base and arm plugins (:class:`ShimBase`,
:class:`ShimArm`) subscribe and receive. Samples keep the youBot PC's own stamps on clock
``"remote"``; the timesync model corrects them (the shim also answers NTP for that).

Wire format, version 1 (all integers big-endian)::

    offset size  field
    0      4     magic  b"YBLS"
    4      1     version (1)
    5      1     type: 1 HELLO, 2 BASE, 3 ARM, 4 STATUS, 5 TWIST, 6 ARM_CMD, 7 BYE
    6      2     flags (0)
    8      4     seq: per-sender, per-type counter (uint32, wraps)
    12     8     t_ns: int64 stamp on the sender's clock (BASE/ARM: the sample's read time)
    20     2     payload length N
    22     2     reserved (0)
    24     N     payload
    24+N   4     CRC-32 (zlib) of bytes 0 .. 24+N-1

Payloads: BASE ``>4i4d4d4I6d`` (ticks, wheel angles rad, wheel velocities rad/s, error flags,
x, y, yaw, vx, vy, wz); ARM ``>BB`` (joint count n, calibrated) then n doubles of position,
n of velocity and n uint32 flags; HELLO a UTF-8 client name; STATUS a UTF-8 message; TWIST
``>3d`` (vx, vy, wz); ARM_CMD ``>B`` n then n doubles. A datagram with a wrong magic, version,
length or CRC is counted (``stats.bad``) and dropped.

Link: the Jetson sends HELLO every ``hello_interval_s`` to the shim's address; the shim
streams to every client heard from in the last ``subscriber_timeout_s``. Either side can
restart: the shim forgets silent clients, the client keeps saying hello. The shim binds a
configured address (``127.0.0.1`` unless told otherwise), never ``0.0.0.0`` by default.
"""

from __future__ import annotations

import collections
import enum
import logging
import math
import socket
import struct
import threading
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from youbotloc.clock import REMOTE, Clock, MonotonicClock, Rate, s_to_ns
from youbotloc.drivers.api import ArmDriver, BaseDriver, Device
from youbotloc.errors import (
    DeviceIOError,
    DeviceTimeoutError,
    ProtocolError,
    SafetyError,
    YoubotlocError,
)
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

log = logging.getLogger(__name__)

MAGIC = b"YBLS"
VERSION = 1
DEFAULT_PORT = 47800
HEADER = struct.Struct(">4sBBHIqHH")
CRC = struct.Struct(">I")
BASE_PAYLOAD = struct.Struct(">4i4d4d4I6d")
TWIST_PAYLOAD = struct.Struct(">3d")
MAX_PAYLOAD = 1200


class PacketType(enum.IntEnum):
    HELLO = 1
    BASE = 2
    ARM = 3
    STATUS = 4
    TWIST = 5
    ARM_CMD = 6
    BYE = 7


@dataclass(frozen=True, slots=True)
class Packet:
    type: int
    seq: int
    t_ns: int
    payload: bytes


def encode_packet(ptype: int, seq: int, t_ns: int, payload: bytes = b"") -> bytes:
    """Frame one datagram (header, payload, CRC-32)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"shim payload too long ({len(payload)} bytes)")
    head = HEADER.pack(MAGIC, VERSION, int(ptype), 0, seq & 0xFFFFFFFF, int(t_ns),
                       len(payload), 0)
    body = head + payload
    return body + CRC.pack(zlib.crc32(body) & 0xFFFFFFFF)


def decode_packet(data: bytes) -> Packet:
    """Parse one datagram; :class:`ProtocolError` for anything foreign or damaged."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("shim packet: expected bytes")
    data = bytes(data)
    if len(data) < HEADER.size + CRC.size:
        raise ProtocolError(f"shim packet: too short ({len(data)} bytes)")
    magic, version, ptype, _flags, seq, t_ns, n, _res = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"shim packet: foreign magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(f"shim packet: version {version}, this side speaks {VERSION}")
    if len(data) != HEADER.size + n + CRC.size:
        raise ProtocolError(f"shim packet: length {len(data)} does not match payload {n}")
    (crc,) = CRC.unpack_from(data, HEADER.size + n)
    if zlib.crc32(data[:HEADER.size + n]) & 0xFFFFFFFF != crc:
        raise ProtocolError("shim packet: CRC mismatch")
    return Packet(ptype, seq, t_ns, data[HEADER.size:HEADER.size + n])


def encode_base(sample: BaseSample) -> bytes:
    """The BASE payload of one sample."""
    w, o = sample.wheels, sample.odometry
    return BASE_PAYLOAD.pack(*(int(t) for t in w.ticks), *w.angle_rad, *w.velocity_rad_s,
                             *(int(f) & 0xFFFFFFFF for f in w.error_flags),
                             o.x, o.y, o.yaw, o.vx, o.vy, o.wz)


def decode_base(pkt: Packet, clock: str = REMOTE) -> BaseSample:
    """A BASE packet back to a :class:`BaseSample` stamped ``pkt.t_ns`` on ``clock``."""
    if len(pkt.payload) != BASE_PAYLOAD.size:
        raise ProtocolError(f"shim BASE payload: {len(pkt.payload)} bytes, "
                            f"expected {BASE_PAYLOAD.size}")
    v = BASE_PAYLOAD.unpack(pkt.payload)
    wheels = WheelState(pkt.t_ns, clock, tuple(v[0:4]), tuple(v[4:8]),  # type: ignore[arg-type]
                        tuple(v[8:12]), tuple(v[12:16]))  # type: ignore[arg-type]
    odo = Odometry(pkt.t_ns, clock, *v[16:22])
    return BaseSample(wheels, odo)


def encode_arm(state: JointState) -> bytes:
    """The ARM payload of one joint state."""
    n = len(state.position_rad)
    vel = tuple(state.velocity_rad_s) + (0.0,) * (n - len(state.velocity_rad_s))
    flags = tuple(state.error_flags) + (0,) * (n - len(state.error_flags))
    return struct.pack(f">BB{n}d{n}d{n}I", n, bool(state.calibrated), *state.position_rad,
                       *vel[:n], *(int(f) & 0xFFFFFFFF for f in flags[:n]))


def decode_arm(pkt: Packet, clock: str = REMOTE) -> JointState:
    """An ARM packet back to a :class:`JointState`."""
    p = pkt.payload
    if len(p) < 2:
        raise ProtocolError("shim ARM payload: too short")
    n, calibrated = p[0], p[1]
    fmt = f">{n}d{n}d{n}I"
    if len(p) != 2 + struct.calcsize(fmt):
        raise ProtocolError(f"shim ARM payload: {len(p)} bytes for {n} joints")
    v = struct.unpack_from(fmt, p, 2)
    return JointState(pkt.t_ns, clock, tuple(v[:n]), tuple(v[n:2 * n]), tuple(v[2 * n:]),
                      bool(calibrated))


def encode_twist(vx: float, vy: float, wz: float) -> bytes:
    return TWIST_PAYLOAD.pack(vx, vy, wz)


def decode_twist(pkt: Packet) -> tuple[float, float, float]:
    if len(pkt.payload) != TWIST_PAYLOAD.size:
        raise ProtocolError("shim TWIST payload: wrong size")
    vx, vy, wz = TWIST_PAYLOAD.unpack(pkt.payload)
    if not all(math.isfinite(v) for v in (vx, vy, wz)):
        raise ProtocolError("shim TWIST payload: not finite")
    return vx, vy, wz


def encode_arm_cmd(q: Sequence[float]) -> bytes:
    return struct.pack(f">B{len(q)}d", len(q), *q)


def decode_arm_cmd(pkt: Packet) -> tuple[float, ...]:
    p = pkt.payload
    if not p or len(p) != 1 + 8 * p[0]:
        raise ProtocolError("shim ARM_CMD payload: wrong size")
    q = struct.unpack_from(f">{p[0]}d", p, 1)
    if not all(math.isfinite(v) for v in q):
        raise ProtocolError("shim ARM_CMD payload: not finite")
    return q


def _udp_socket(host: str) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.socket(family, socket.SOCK_DGRAM)


# --------------------------------------------------------------------------------------------
# youBot PC side


@dataclass
class ServerStats:
    base_sent: int = 0
    arm_sent: int = 0
    read_errors: int = 0
    bad: int = 0
    subscribers: int = 0
    commands: int = 0
    refused_commands: int = 0


class ShimServer:
    """Reads the base (and arm) and streams samples to subscribers (the youBot PC side).

    Args:
        base: an open-able base driver (any plugin but ``shim``), or None.
        arm: an arm driver, or None.
        clock: the clock samples are stamped on (the one the NTP server serves).
        host, port: the address to bind (a configured LAN address; loopback by default).
        rate_hz: base read rate; arm_rate_hz: arm read rate.
        subscriber_timeout_s: forget a client not heard from for this long.
        allow_commands: obey TWIST / ARM_CMD packets from subscribers.
    """

    poll_s: ClassVar[float] = 0.0

    def __init__(self, base: BaseDriver | None, arm: ArmDriver | None, *, clock: Clock,
                 host: str = "127.0.0.1", port: int = DEFAULT_PORT, rate_hz: float = 100.0,
                 arm_rate_hz: float = 20.0, subscriber_timeout_s: float = 3.0,
                 allow_commands: bool = False, max_subscribers: int = 8) -> None:
        self.base = base
        self.arm = arm
        self.clock = clock
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self.arm_rate_hz = arm_rate_hz
        self.subscriber_timeout_s = subscriber_timeout_s
        self.allow_commands = allow_commands
        self.max_subscribers = max_subscribers
        self.stats = ServerStats()
        self._subs: dict[Any, float] = {}
        self._seq = collections.Counter[int]()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        # pace on a monotonic clock: the stamp clock (realtime) may be stepped by NTP
        self._pace: Clock = clock if clock.is_virtual else MonotonicClock()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            return self.host, self.port
        a = self._sock.getsockname()
        return str(a[0]), int(a[1])

    def start(self) -> ShimServer:
        """Bind and start the loop thread; :class:`DeviceIOError` if the address is taken."""
        sock = _udp_socket(self.host)
        try:
            sock.bind((self.host, self.port))
        except OSError as err:
            sock.close()
            raise DeviceIOError(f"shim cannot bind {self.host}:{self.port}: "
                                f"{err.strerror or err}") from err
        sock.setblocking(False)
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="shim-server", daemon=True)
        self._thread.start()
        log.info("shim streaming on %s:%d (base %s, arm %s)", *self.address,
                 type(self.base).__name__ if self.base else "none",
                 type(self.arm).__name__ if self.arm else "none")
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._sock is not None:
            for addr in list(self._subs):
                self._send(addr, PacketType.BYE, b"")
            self._sock.close()
            self._sock = None

    def __enter__(self) -> ShimServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the loop ends (``stop`` from another thread) or ``timeout_s`` passes."""
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _send(self, addr: Any, ptype: int, payload: bytes, t_ns: int | None = None) -> None:
        assert self._sock is not None
        seq = self._seq[ptype]
        self._seq[ptype] += 1
        pkt = encode_packet(ptype, seq, self.clock.now_ns() if t_ns is None else t_ns, payload)
        try:
            self._sock.sendto(pkt, addr)
        except OSError as err:  # a client that went away: it will be forgotten
            log.debug("shim send to %s: %s", addr, err)

    def _broadcast(self, ptype: int, payload: bytes, t_ns: int) -> int:
        for addr in list(self._subs):
            self._send_same(addr, ptype, payload, t_ns)
        self._seq[ptype] += 1
        return len(self._subs)

    def _send_same(self, addr: Any, ptype: int, payload: bytes, t_ns: int) -> None:
        assert self._sock is not None
        pkt = encode_packet(ptype, self._seq[ptype], t_ns, payload)
        try:
            self._sock.sendto(pkt, addr)
        except OSError as err:
            log.debug("shim send to %s: %s", addr, err)

    def _status(self, text: str) -> None:
        self._broadcast(PacketType.STATUS, text.encode("utf-8")[:MAX_PAYLOAD],
                        self.clock.now_ns())

    def _poll(self) -> None:
        assert self._sock is not None
        now = time.monotonic()
        while True:
            try:
                data, addr = self._sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            try:
                pkt = decode_packet(data)
            except ProtocolError as err:
                self.stats.bad += 1
                log.debug("shim: dropped a packet from %s: %s", addr, err)
                continue
            if pkt.type == PacketType.HELLO:
                if addr not in self._subs:
                    if len(self._subs) >= self.max_subscribers:
                        continue
                    log.info("shim: client %s subscribed (%s)", addr,
                             pkt.payload.decode("utf-8", "replace"))
                self._subs[addr] = now
            elif pkt.type == PacketType.BYE:
                self._subs.pop(addr, None)
            elif pkt.type in (PacketType.TWIST, PacketType.ARM_CMD):
                self._command(pkt, addr)
            else:
                self.stats.bad += 1
        for addr, seen in list(self._subs.items()):
            if now - seen > self.subscriber_timeout_s:
                log.info("shim: client %s went silent, forgetting it", addr)
                del self._subs[addr]
        self.stats.subscribers = len(self._subs)

    def _command(self, pkt: Packet, addr: Any) -> None:
        if addr not in self._subs or not self.allow_commands:
            self.stats.refused_commands += 1
            self._send(addr, PacketType.STATUS, b"commands are disabled on this shim "
                       b"(start it with --allow-commands)")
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
        except (YoubotlocError, NotImplementedError) as err:
            self.stats.refused_commands += 1
            self._send(addr, PacketType.STATUS, f"command refused: {err}".encode()[:MAX_PAYLOAD])

    def _run(self) -> None:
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


# --------------------------------------------------------------------------------------------
# Jetson side


@dataclass(frozen=True)
class ShimConfig:
    """Params of the ``shim`` base and arm plugins (the Jetson side)."""

    host: str = field(default="127.0.0.1", metadata={"min_len": 1})
    port: int = field(default=DEFAULT_PORT, metadata={"min": 1, "max": 65535})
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
    bad: int = 0
    lost: int = 0  # sequence gaps
    dropped: int = 0  # queue overflow
    skipped: int = 0  # older samples passed over by read() in ``latest`` mode
    drops: int = 0  # link drops
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (last before, first after), ns
    last_status: str = ""


class ShimLink:
    """The Jetson end of the link, shared by the ``shim`` base and arm plugins of one context."""

    recv_poll_s: ClassVar[float] = 0.05

    def __init__(self, config: ShimConfig) -> None:
        self.config = config
        self.stats = LinkStats()
        self._cond = threading.Condition()
        self._queues: dict[int, collections.deque[Any]] = {
            PacketType.BASE: collections.deque(), PacketType.ARM: collections.deque()}
        self._last_seq: dict[int, int] = {}
        self._last_rx = 0.0
        self._last_t_ns: dict[int, int] = {}
        self._down = True
        self._users = 0
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tx_seq = 0

    @property
    def where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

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
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.send(encode_packet(PacketType.BYE, 0, 0))
            except OSError:
                pass
            sock.close()

    def send(self, ptype: int, payload: bytes) -> None:
        """Send one packet to the shim (commands)."""
        if self._sock is None:
            raise DeviceIOError(f"shim link to {self.where} is not open")
        self._tx_seq += 1
        try:
            self._sock.send(encode_packet(ptype, self._tx_seq, 0, payload))
        except OSError as err:
            raise DeviceIOError(f"shim {self.where}: {err}") from err

    def _hello(self) -> None:
        try:
            assert self._sock is not None
            self._sock.send(encode_packet(PacketType.HELLO, 0, 0, b"youbotloc"))
        except OSError as err:  # shim not up yet (ICMP refused): keep trying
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
                log.warning("shim link to %s lost (no packet for %.1f s)", self.where,
                            self.config.gap_s)
            try:
                assert self._sock is not None
                data = self._sock.recv(2048)
            except TimeoutError:
                continue
            except OSError:  # ConnectionRefused from a previous send: shim down
                time.sleep(self.recv_poll_s)
                continue
            self._receive(data)

    def _receive(self, data: bytes) -> None:
        try:
            pkt = decode_packet(data)
            item: Any = None
            if pkt.type == PacketType.BASE:
                item = decode_base(pkt)
            elif pkt.type == PacketType.ARM:
                item = decode_arm(pkt)
            elif pkt.type == PacketType.STATUS:
                self.stats.last_status = pkt.payload.decode("utf-8", "replace")
                log.warning("shim %s: %s", self.where, self.stats.last_status)
            elif pkt.type == PacketType.BYE:
                log.info("shim %s said goodbye", self.where)
                self.reset_sequence()
            else:
                raise ProtocolError(f"shim packet: unexpected type {pkt.type}")
        except ProtocolError as err:
            self.stats.bad += 1
            log.debug("shim: dropped a packet: %s", err)
            return
        now = time.monotonic()
        with self._cond:
            self.stats.received += 1
            if item is None:
                return
            if self._down:
                if self._last_t_ns:
                    self.stats.gaps.append((max(self._last_t_ns.values()), pkt.t_ns))
                    log.info("shim link to %s back", self.where)
                self._down = False
                self._last_seq.clear()  # the shim may have restarted: its counters too
            self._last_rx = now
            last = self._last_seq.get(pkt.type)
            if last is not None:
                step = (pkt.seq - last) & 0xFFFFFFFF
                if step == 0 or (step > 0x7FFFFFFF and pkt.seq > 16):
                    return  # duplicate or reordered-old
                if 1 < step < 1_000_000:
                    self.stats.lost += step - 1
            self._last_seq[pkt.type] = pkt.seq
            self._last_t_ns[pkt.type] = pkt.t_ns
            q = self._queues[pkt.type]
            if len(q) >= self.config.queue:
                q.popleft()
                self.stats.dropped += 1
            q.append(item)
            self._cond.notify_all()

    def reset_sequence(self) -> None:
        """Forget sequence numbers (after a shim restart they begin at 0 again)."""
        with self._cond:
            self._last_seq.clear()

    def take(self, ptype: int, timeout_s: float, what: str, latest: bool = False) -> Any:
        """The oldest (``latest``: newest) queued sample of ``ptype``, waiting up to
        ``timeout_s`` (real time) for one."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            q = self._queues[ptype]
            while not q:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    extra = f"; shim says: {self.stats.last_status}" if self.stats.last_status \
                        else " (is 'youbotloc shim' running on the youBot PC and bound to " \
                             "this address?)"
                    raise DeviceTimeoutError(f"no {what} sample from shim {self.where} for "
                                             f"{timeout_s:.1f} s{extra}")
                self._cond.wait(remaining)
            if latest:
                item = q.pop()
                self.stats.skipped += len(q)
                q.clear()
                return item
            return q.popleft()


def _link(ctx: Any, config: ShimConfig) -> ShimLink:
    link: ShimLink = ctx.shared(f"shim:{config.host}:{config.port}", lambda: ShimLink(config))
    return link


class _ShimDevice(Device):
    """What the shim base and arm share: one use of the context's :class:`ShimLink`."""

    def __init__(self, config: ShimConfig, ctx: Any) -> None:
        self.config = config
        self.link = _link(ctx, config)
        self._open = False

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


class ShimBase(_ShimDevice, BaseDriver):
    """``shim`` base: samples from ``youbotloc shim`` on the youBot PC (stamped ``remote``).

    ``read()`` returns the newest sample not yet returned (``mode: queue``: every sample in
    order), waiting up to ``read_timeout_s`` for one. ``set_velocity`` forwards a twist (the
    shim must allow commands).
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

    @property
    def stats(self) -> LinkStats:
        return self.link.stats

    def describe(self) -> dict[str, Any]:
        return {"plugin": "ShimBase", "shim": self.link.where}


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

    def describe(self) -> dict[str, Any]:
        return {"plugin": "ShimArm", "shim": self.link.where}
