"""The shim's wire format: authenticated datagrams, key files, cookies and the replay window.

Pure codecs and small state machines with no sockets; :mod:`.server` and :mod:`.client` move
the bytes. Wire format, version 2 (all integers big-endian)::

    offset size  field
    0      4     magic  b"YBLS"
    4      1     version (2)
    5      1     type: 1 HELLO, 2 BASE, 3 ARM, 4 STATUS, 5 TWIST, 6 ARM_CMD, 7 BYE, 8 COOKIE
    6      2     flags (0)
    8      8     session: chosen at random by the Jetson side for each subscription
    16     8     seq: per-sender, per-session counter (uint64, the first packet is 1)
    24     8     t_ns: int64 stamp on the sender's clock (BASE/ARM: the sample's read time)
    32     2     payload length N
    34     2     reserved (0)
    36     N     payload
    36+N   16    tag: HMAC-SHA256(key, bytes 0 .. 36+N-1), first 16 bytes

The tag replaces version 1's CRC-32: it detects damage and, with a pre-shared key, forgery.
Without a key both sides use :data:`NO_KEY`, which is public: integrity only, no
authentication (the shim then refuses commands).
"""

from __future__ import annotations

import enum
import hmac
import math
import os
import secrets
import stat
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbotloc.clock import REMOTE
from youbotloc.errors import ConfigError, ProtocolError
from youbotloc.files import open_regular
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

MAGIC = b"YBLS"
VERSION = 2
DEFAULT_PORT = 47800
HEADER = struct.Struct(">4sBBHQQqHH")
TAG_SIZE = 16
MAX_PAYLOAD = 1200
MAX_DATAGRAM = HEADER.size + MAX_PAYLOAD + TAG_SIZE
BASE_PAYLOAD = struct.Struct(">4i4d4d4I6d")
TWIST_PAYLOAD = struct.Struct(">3d")
COOKIE_SIZE = 16
#: the key both sides use when none is configured: public, so integrity only
NO_KEY = b"youbotloc shim: no key configured (integrity only)"
KEY_BYTES = 32
#: joint count of the youBot arm (the ARM payload must carry exactly this many)
ARM_JOINTS = 5
#: longest peer-supplied name or message that is logged
MAX_NAME = 64
MAX_TEXT = 200
#: the STATUS a shim sends a client it has no subscriber slot for, followed by the number of
#: slots (short enough for the smallest HELLO: a reply is never larger than its request)
SLOTS_FULL = "slots full: "
KEYGEN_HINT = "make one with 'youbotloc shim keygen --out /etc/youbotloc/shim.key'"

#: plausibility limits of decoded samples (beyond them a value is "absurd"): metres, radians,
#: m/s, rad/s. Far outside anything a youBot does, well inside what float maths keeps exact.
LIMITS = {"position_m": 1e6, "yaw_rad": 1e6, "speed_m_s": 20.0, "turn_rad_s": 100.0,
          "wheel_angle_rad": 1e9, "wheel_rad_s": 1e4, "joint_rad": 100.0, "joint_rad_s": 1e3}


class PacketType(enum.IntEnum):
    HELLO = 1
    BASE = 2
    ARM = 3
    STATUS = 4
    TWIST = 5
    ARM_CMD = 6
    BYE = 7
    COOKIE = 8


class PacketError(ProtocolError):
    """A datagram or payload refused; ``reason`` is the short name it is counted under."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Packet:
    type: int
    session: int
    seq: int
    t_ns: int
    payload: bytes


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.digest(key, body, "sha256")[:TAG_SIZE]


def encode_packet(key: bytes, ptype: int, session: int, seq: int, t_ns: int,
                  payload: bytes = b"") -> bytes:
    """Frame one datagram (header, payload, tag)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"shim payload too long ({len(payload)} bytes)")
    body = HEADER.pack(MAGIC, VERSION, int(ptype), 0, session & 0xFFFFFFFFFFFFFFFF,
                       seq & 0xFFFFFFFFFFFFFFFF, int(t_ns), len(payload), 0) + payload
    return body + _tag(key, body)


def version_of(data: bytes) -> int | None:
    """The protocol version a datagram claims, or None if it is not a shim datagram."""
    if len(data) < 5 or data[:4] != MAGIC:
        return None
    return data[4]


def decode_packet(key: bytes, data: bytes) -> Packet:
    """Check and parse one datagram; :class:`PacketError` for anything foreign, damaged or
    not made with ``key``."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise PacketError("type", "shim packet: expected bytes")
    data = bytes(data)
    version = version_of(data)
    if version is None:
        raise PacketError("magic", "shim packet: not a shim datagram")
    if version != VERSION:
        raise PacketError("version", f"the shim peer speaks protocol version {version}, this "
                                     f"side speaks {VERSION}: install the same youbotloc "
                                     f"version on the youBot PC and the Jetson")
    if len(data) < HEADER.size + TAG_SIZE:
        raise PacketError("short", f"shim packet: too short ({len(data)} bytes)")
    _m, _v, ptype, _flags, session, seq, t_ns, n, _res = HEADER.unpack_from(data)
    if len(data) != HEADER.size + n + TAG_SIZE:
        raise PacketError("length", f"shim packet: length {len(data)} does not match "
                                    f"payload {n}")
    end = HEADER.size + n
    if not hmac.compare_digest(_tag(key, data[:end]), data[end:]):
        raise PacketError("mac", "shim packet: authentication failed (damaged, or made with "
                                 "another key)")
    return Packet(ptype, session, seq, t_ns, data[HEADER.size:end])


# -- payloads ---------------------------------------------------------------------------------

def _check_numbers(what: str, values: Sequence[float], limit: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise PacketError("nonfinite", f"shim {what}: not finite ({v})")
        if abs(v) > limit:
            raise PacketError("absurd", f"shim {what}: {v:g} is beyond {limit:g}")


def encode_base(sample: BaseSample) -> bytes:
    """The BASE payload of one sample."""
    w, o = sample.wheels, sample.odometry
    return BASE_PAYLOAD.pack(*(int(t) for t in w.ticks), *w.angle_rad, *w.velocity_rad_s,
                             *(int(f) & 0xFFFFFFFF for f in w.error_flags),
                             o.x, o.y, o.yaw, o.vx, o.vy, o.wz)


def decode_base(pkt: Packet, clock: str = REMOTE) -> BaseSample:
    """A BASE packet back to a :class:`BaseSample` stamped ``pkt.t_ns`` on ``clock``.

    Non-finite numbers and values beyond :data:`LIMITS` raise :class:`PacketError`
    (``nonfinite`` / ``absurd``).
    """
    if len(pkt.payload) != BASE_PAYLOAD.size:
        raise PacketError("payload", f"shim BASE payload: {len(pkt.payload)} bytes, "
                                     f"expected {BASE_PAYLOAD.size}")
    v = BASE_PAYLOAD.unpack(pkt.payload)
    _check_numbers("wheel angle", v[4:8], LIMITS["wheel_angle_rad"])
    _check_numbers("wheel velocity", v[8:12], LIMITS["wheel_rad_s"])
    _check_numbers("odometry position", v[16:18], LIMITS["position_m"])
    _check_numbers("odometry yaw", v[18:19], LIMITS["yaw_rad"])
    _check_numbers("odometry velocity", v[19:21], LIMITS["speed_m_s"])
    _check_numbers("odometry turn rate", v[21:22], LIMITS["turn_rad_s"])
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


def decode_arm(pkt: Packet, clock: str = REMOTE, joints: int | None = ARM_JOINTS) -> JointState:
    """An ARM packet back to a :class:`JointState`: exactly ``joints`` joints (None: any),
    finite and within :data:`LIMITS`, else :class:`PacketError`."""
    p = pkt.payload
    if len(p) < 2:
        raise PacketError("payload", "shim ARM payload: too short")
    n, calibrated = p[0], p[1]
    fmt = f">{n}d{n}d{n}I"
    if len(p) != 2 + struct.calcsize(fmt):
        raise PacketError("payload", f"shim ARM payload: {len(p)} bytes for {n} joints")
    if joints is not None and n != joints:
        raise PacketError("arm_joints", f"shim ARM payload: {n} joints, the arm has {joints}")
    v = struct.unpack_from(fmt, p, 2)
    _check_numbers("joint angle", v[:n], LIMITS["joint_rad"])
    _check_numbers("joint velocity", v[n:2 * n], LIMITS["joint_rad_s"])
    return JointState(pkt.t_ns, clock, tuple(v[:n]), tuple(v[n:2 * n]), tuple(v[2 * n:]),
                      bool(calibrated))


def encode_twist(vx: float, vy: float, wz: float) -> bytes:
    return TWIST_PAYLOAD.pack(vx, vy, wz)


def decode_twist(pkt: Packet) -> tuple[float, float, float]:
    if len(pkt.payload) != TWIST_PAYLOAD.size:
        raise PacketError("payload", "shim TWIST payload: wrong size")
    vx, vy, wz = TWIST_PAYLOAD.unpack(pkt.payload)
    _check_numbers("TWIST", (vx, vy, wz), max(LIMITS["speed_m_s"], LIMITS["turn_rad_s"]))
    return vx, vy, wz


def encode_arm_cmd(q: Sequence[float]) -> bytes:
    return struct.pack(f">B{len(q)}d", len(q), *q)


def decode_arm_cmd(pkt: Packet) -> tuple[float, ...]:
    p = pkt.payload
    if not p or len(p) != 1 + 8 * p[0]:
        raise PacketError("payload", "shim ARM_CMD payload: wrong size")
    q = struct.unpack_from(f">{p[0]}d", p, 1)
    _check_numbers("ARM_CMD", q, LIMITS["joint_rad"])
    return q


def encode_hello(name: str, cookie: bytes | None) -> bytes:
    """HELLO payload: the cookie (16 zero bytes before the shim gave one), then the name."""
    return (cookie or bytes(COOKIE_SIZE)) + name.encode("ascii", "replace")[:MAX_NAME]


def decode_hello(pkt: Packet) -> tuple[bytes | None, str]:
    """(cookie or None, sanitised name) of a HELLO."""
    p = pkt.payload
    if len(p) < COOKIE_SIZE:
        raise PacketError("payload", "shim HELLO payload: too short for a cookie")
    cookie = p[:COOKIE_SIZE]
    return (None if cookie == bytes(COOKIE_SIZE) else cookie), printable(p[COOKIE_SIZE:],
                                                                          MAX_NAME)


def printable(raw: bytes | str, limit: int = MAX_TEXT) -> str:
    """Peer-supplied text made safe to log: printable ASCII only (anything else, newlines and
    escape sequences included, becomes ``?``), at most ``limit`` characters (``...`` marks a
    cut)."""
    text = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else raw
    clean = "".join(c if " " <= c <= "~" else "?" for c in text)
    return clean if len(clean) <= limit else clean[:limit - 3] + "..."


# -- keys -------------------------------------------------------------------------------------

def write_key(path: str | Path) -> Path:
    """Write a new random key to ``path`` with mode 0600; :class:`ConfigError` if the file
    exists (a key is never overwritten) or cannot be written."""
    p = Path(path)
    text = secrets.token_hex(KEY_BYTES) + "\n"
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        raise ConfigError(f"{p} exists: a shim key is never overwritten (remove it first, "
                          f"then give the new key to both sides)") from None
    except OSError as err:
        raise ConfigError(f"cannot create shim key {p}: {err.strerror or err}") from err
    try:
        os.fchmod(fd, 0o600)  # whatever the umask did
        os.write(fd, text.encode("ascii"))
    except OSError as err:
        os.close(fd)
        p.unlink(missing_ok=True)
        raise ConfigError(f"cannot write shim key {p}: {err.strerror or err}") from err
    os.close(fd)
    return p


def load_key(path: str | Path) -> bytes:
    """The key in ``path``; :class:`ConfigError` when it is missing, readable by group or
    others, or not a key made by :func:`write_key`."""
    p = Path(path)
    try:  # the one input check: regular (a FIFO must not hang the start), small, not a link
        with open_regular(p, what="shim key", max_bytes=256, error=ConfigError,
                          follow_symlinks=False) as f:
            st = os.fstat(f.fileno())
            if st.st_mode & 0o077:
                raise ConfigError(f"shim key {p} is readable by others (mode "
                                  f"{stat.S_IMODE(st.st_mode):04o}): chmod 600 {p}")
            raw = f.read(256)
    except FileNotFoundError:
        raise ConfigError(f"shim key {p} does not exist: {KEYGEN_HINT}") from None
    text = raw.decode("ascii", "replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"shim key {p} is not a key ({KEY_BYTES * 2} hex digits): "
                          f"{KEYGEN_HINT}")
    return key


# -- address cookies --------------------------------------------------------------------------

class CookieJar:
    """Stateless address cookies: HMAC(server secret, peer address, time bucket).

    A new address gets a cookie back (no larger than its request) and must echo it before
    any stream is sent there, so a spoofed source address draws nothing. A cookie is good
    for the bucket it was made in and the next one (``bucket_s`` to ``2 * bucket_s``).
    """

    def __init__(self, *, bucket_s: float = 30.0, secret: bytes | None = None,
                 now: Callable[[], float] = time.monotonic) -> None:
        self.bucket_s = bucket_s
        self._secret = secret or secrets.token_bytes(32)
        self._now = now

    def _make(self, addr: Any, bucket: int) -> bytes:
        msg = f"{addr[0]}|{addr[1]}|{bucket}".encode()
        return hmac.digest(self._secret, msg, "sha256")[:COOKIE_SIZE]

    def make(self, addr: Any) -> bytes:
        return self._make(addr, int(self._now() // self.bucket_s))

    def check(self, addr: Any, cookie: bytes | None) -> bool:
        if cookie is None or len(cookie) != COOKIE_SIZE:
            return False
        b = int(self._now() // self.bucket_s)
        return any(hmac.compare_digest(self._make(addr, k), cookie) for k in (b, b - 1))


# -- replay window ----------------------------------------------------------------------------

class ReplayWindow:
    """A sliding anti-replay window on a 64-bit sequence number (as IPsec's, RFC 4303).

    Sequence numbers of a session start at 1. A number already seen, or older than the
    window, is a ``replay``; one more than ``max_jump`` ahead of the highest seen is a
    ``seq_jump`` (even an authenticated sender never skips that many: the link would have
    dropped and a new session begun). ``ordered`` callers (samples, commands) also refuse an
    unseen number below the highest (``late``): a stale command is not obeyed late.
    """

    SIZE = 64

    def __init__(self, max_jump: int = 1 << 16) -> None:
        self.max_jump = max_jump
        self.highest = 0
        self._bits = 0  # bit i: highest - i seen

    def check(self, seq: int, *, ordered: bool = False) -> str | None:
        """Why ``seq`` would be refused, or None (nothing is updated)."""
        if seq > self.highest:
            return "seq_jump" if seq - self.highest > self.max_jump else None
        back = self.highest - seq
        if back >= self.SIZE or seq <= 0 or (self._bits >> back) & 1:
            return "replay"
        return "late" if ordered else None

    def accept(self, seq: int) -> int:
        """Record ``seq`` (already checked); the count of numbers it skips (lost so far)."""
        if seq > self.highest:
            shift = seq - self.highest
            self._bits = ((self._bits << shift) | 1) & ((1 << self.SIZE) - 1) \
                if shift < self.SIZE else 1
            skipped = shift - 1
            self.highest = seq
            return skipped
        self._bits |= 1 << (self.highest - seq)
        return -1  # a late arrival fills a gap counted before
