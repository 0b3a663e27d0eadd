"""SNTP (RFC 4330 / NTPv4) packet codec: pure functions, no I/O.

Every time here is an ``int`` of **Unix-epoch nanoseconds** on the realtime clock of whoever
stamped it. On the wire a timestamp is 32-bit seconds since 1900-01-01 plus a 32-bit fraction;
:func:`unix_ns_to_ntp` and :func:`ntp_to_unix_ns` convert (exactly: one fraction unit is 0.23 ns,
so a nanosecond survives the round trip).

Client side::

    req = build_request(t1)                 # t1: local realtime when sent
    ... send req, receive data at t4 ...
    reply = parse_reply(data, request=req)  # checks mode, originate, stratum, KoD
    offset_ns, delay_ns = offset_delay(t1, reply.t2_unix_ns, reply.t3_unix_ns, t4)

Server side (the simulated youBot PC, :class:`youbotloc.timesync.server.NtpServer`)::

    data = build_reply(request, t2, t3, stratum=8)

Sign conventions (NTPv4 §8): ``offset = ((T2 - T1) + (T3 - T4)) / 2`` is the server's clock
minus the client's; it is positive when the client is behind (the remote is ahead).
``delay = (T4 - T1) - (T3 - T2)`` (RFC 2030 misprints the last term as ``T2 - T3``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from youbotloc.timesync.errors import (
    BadReplyError,
    KissOfDeathError,
    OriginateMismatchError,
    UnsynchronisedServerError,
)

__all__ = [
    "JAN_1970", "NTP_PORT", "NTP_VERSION", "MODE_CLIENT", "MODE_SERVER", "PACKET_SIZE",
    "LOCAL_REF_ID", "NtpPacket", "ServerReply",
    "unix_ns_to_ntp", "ntp_to_unix_ns", "ns_to_ntp_short", "ntp_short_to_ns",
    "encode_packet", "decode_packet", "build_request", "parse_reply", "build_reply",
    "offset_delay", "format_ref_id",
]

#: seconds from 1900-01-01 (NTP era 0) to 1970-01-01 (Unix epoch), ``JAN_1970`` in chrony.
JAN_1970 = 0x83AA7E80  # 2 208 988 800
NTP_PORT = 123
NTP_VERSION = 4
MODE_CLIENT = 3
MODE_SERVER = 4
MODE_BROADCAST = 5
PACKET_SIZE = 48
#: chrony's reference ID in ``local`` mode, 127.127.1.1.
LOCAL_REF_ID = b"\x7f\x7f\x01\x01"
LEAP_UNSYNCHRONISED = 3
STRATUM_UNSYNCHRONISED = 16

_NS = 1_000_000_000
_ERA_NS = (1 << 32) * _NS
_HEADER = struct.Struct("!BBbbII4sQQQQ")
assert _HEADER.size == PACKET_SIZE


def unix_ns_to_ntp(t_unix_ns: int) -> int:
    """Unix-epoch ns to a 64-bit NTP timestamp (seconds since 1900 << 32 | fraction).

    Seconds wrap modulo 2**32 (NTP eras); the fraction is rounded to the nearest unit.
    """
    secs, ns = divmod(int(t_unix_ns), _NS)
    frac = (ns * (1 << 32) + _NS // 2) // _NS
    if frac >> 32:  # rounding carried into the seconds
        secs += 1
        frac = 0
    return (((secs + JAN_1970) & 0xFFFFFFFF) << 32) | frac


def ntp_to_unix_ns(ntp: int, pivot_unix_ns: int | None = None) -> int:
    """A 64-bit NTP timestamp to Unix-epoch ns.

    Args:
        ntp: the timestamp as an unsigned 64-bit int.
        pivot_unix_ns: a time known to lie within 68 years of the result (the client's own
            clock); the NTP era is chosen so the result is nearest to it. Without it, RFC 4330
            §3: seconds with the top bit set are era 0 (1968-2036), otherwise era 1 (2036-2104).
    """
    secs = (ntp >> 32) & 0xFFFFFFFF
    frac = ntp & 0xFFFFFFFF
    t = (secs - JAN_1970) * _NS + (frac * _NS + (1 << 31)) // (1 << 32)
    if pivot_unix_ns is None:
        return t if secs & 0x80000000 else t + _ERA_NS
    k = (int(pivot_unix_ns) - t + _ERA_NS // 2) // _ERA_NS
    return t + k * _ERA_NS


def ns_to_ntp_short(ns: int) -> int:
    """Non-negative ns to NTP short format (16.16 fixed-point seconds), saturating."""
    if ns <= 0:
        return 0
    v = (int(ns) * (1 << 16) + _NS // 2) // _NS
    return min(v, 0xFFFFFFFF)


def ntp_short_to_ns(v: int) -> int:
    """NTP short format (16.16 seconds) to ns."""
    return (int(v) * _NS + (1 << 15)) // (1 << 16)


@dataclass(frozen=True)
class NtpPacket:
    """The 48-byte NTP header. Timestamps are raw 64-bit NTP values (so the originate check is
    exact); root delay and dispersion are raw 16.16 values (see :func:`ntp_short_to_ns`)."""

    leap: int = 0
    version: int = NTP_VERSION
    mode: int = MODE_CLIENT
    stratum: int = 0
    poll: int = 0
    precision: int = 0
    root_delay: int = 0
    root_dispersion: int = 0
    ref_id: bytes = b"\x00\x00\x00\x00"
    reference_ts: int = 0
    originate_ts: int = 0
    receive_ts: int = 0
    transmit_ts: int = 0


def encode_packet(p: NtpPacket) -> bytes:
    """Pack an :class:`NtpPacket` into 48 bytes (big-endian).

    Raises:
        ValueError: a field is out of its range.
    """
    if not (0 <= p.leap <= 3 and 0 <= p.version <= 7 and 0 <= p.mode <= 7):
        raise ValueError(f"leap/version/mode out of range: {p.leap}/{p.version}/{p.mode}")
    if len(p.ref_id) != 4:
        raise ValueError("ref_id must be 4 bytes")
    try:
        return _HEADER.pack(
            (p.leap << 6) | (p.version << 3) | p.mode, p.stratum, p.poll, p.precision,
            p.root_delay, p.root_dispersion, p.ref_id, p.reference_ts, p.originate_ts,
            p.receive_ts, p.transmit_ts)
    except struct.error as err:
        raise ValueError(f"NTP field out of range: {err}") from err


def decode_packet(data: bytes) -> NtpPacket:
    """Unpack the first 48 bytes of an NTP packet (extension fields and MAC are ignored).

    Raises:
        BadReplyError: fewer than 48 bytes.
    """
    if len(data) < PACKET_SIZE:
        raise BadReplyError(f"NTP packet too short: {len(data)} bytes, need {PACKET_SIZE}")
    (lvm, stratum, poll, precision, root_delay, root_disp, ref_id, ref_ts, org_ts, rx_ts,
     tx_ts) = _HEADER.unpack_from(data)
    return NtpPacket(leap=lvm >> 6, version=(lvm >> 3) & 7, mode=lvm & 7, stratum=stratum,
                     poll=poll, precision=precision, root_delay=root_delay,
                     root_dispersion=root_disp, ref_id=ref_id, reference_ts=ref_ts,
                     originate_ts=org_ts, receive_ts=rx_ts, transmit_ts=tx_ts)


def build_request(t1_unix_ns: int, *, version: int = NTP_VERSION, poll: int = 0) -> bytes:
    """A 48-byte client request (byte 0 = ``0x23`` for v4) whose transmit timestamp is ``t1``.

    The server echoes the transmit timestamp as the reply's originate timestamp, which is how
    :func:`parse_reply` matches a reply to its request.
    """
    return encode_packet(NtpPacket(version=version, mode=MODE_CLIENT, poll=poll,
                                   transmit_ts=unix_ns_to_ntp(t1_unix_ns)))


@dataclass(frozen=True)
class ServerReply:
    """What a client needs from a server reply; times in Unix-epoch ns on the server's clock."""

    t2_unix_ns: int
    t3_unix_ns: int
    stratum: int
    ref_id: bytes
    leap: int
    version: int
    poll: int
    precision: int
    root_delay_ns: int
    root_dispersion_ns: int
    reference_unix_ns: int | None


def format_ref_id(ref_id: bytes, stratum: int) -> str:
    """A reference ID as people read it: ASCII (``LOCL``, ``GPS``, KoD codes) for stratum 0/1,
    otherwise an IPv4 address (``127.127.1.1`` is chrony's local mode)."""
    if stratum <= 1:
        text = ref_id.rstrip(b"\x00")
        if text and all(32 <= c < 127 for c in text):
            return text.decode("ascii")
    return ".".join(str(b) for b in ref_id)


def parse_reply(data: bytes, *, request: bytes, pivot_unix_ns: int | None = None) -> ServerReply:
    """Check and decode a server reply to ``request``.

    Args:
        data: the UDP payload received.
        request: the exact bytes sent (its transmit timestamp must come back as originate).
        pivot_unix_ns: the client's time, to resolve NTP eras (see :func:`ntp_to_unix_ns`);
            defaults to the request's own transmit time.

    Raises:
        BadReplyError: short packet, not a server reply, zero receive/transmit timestamps.
        OriginateMismatchError: the originate timestamp is not the request's transmit.
        KissOfDeathError: stratum 0 (the code is the reference ID in ASCII).
        UnsynchronisedServerError: stratum 16 or leap indicator 3.
    """
    p = decode_packet(data)
    sent = decode_packet(request)
    if p.mode not in (MODE_SERVER, MODE_BROADCAST):
        raise BadReplyError(f"NTP reply has mode {p.mode}, expected {MODE_SERVER} (server)")
    if p.originate_ts != sent.transmit_ts:
        raise OriginateMismatchError(
            f"NTP reply originate timestamp {p.originate_ts:#018x} does not match the request "
            f"transmit {sent.transmit_ts:#018x} (stale or foreign reply)")
    if p.stratum == 0:
        code = p.ref_id.rstrip(b"\x00").decode("ascii", "replace") or "?"
        raise KissOfDeathError(code)
    if p.stratum >= STRATUM_UNSYNCHRONISED or p.leap == LEAP_UNSYNCHRONISED:
        raise UnsynchronisedServerError(
            f"NTP server is not synchronised (stratum {p.stratum}, leap {p.leap}); on chrony "
            "add 'local stratum 8' or wait until it has synchronised")
    if p.receive_ts == 0 or p.transmit_ts == 0:
        raise BadReplyError("NTP reply has a zero receive or transmit timestamp")
    pivot = ntp_to_unix_ns(sent.transmit_ts) if pivot_unix_ns is None else pivot_unix_ns
    return ServerReply(
        t2_unix_ns=ntp_to_unix_ns(p.receive_ts, pivot),
        t3_unix_ns=ntp_to_unix_ns(p.transmit_ts, pivot),
        stratum=p.stratum, ref_id=p.ref_id, leap=p.leap, version=p.version, poll=p.poll,
        precision=p.precision, root_delay_ns=ntp_short_to_ns(p.root_delay),
        root_dispersion_ns=ntp_short_to_ns(p.root_dispersion),
        reference_unix_ns=ntp_to_unix_ns(p.reference_ts, pivot) if p.reference_ts else None)


def build_reply(
    request: bytes, t2_unix_ns: int, t3_unix_ns: int, *, stratum: int = 8,
    ref_id: bytes = LOCAL_REF_ID, reference_unix_ns: int | None = None, precision: int = -20,
    leap: int = 0, root_delay_ns: int = 0, root_dispersion_ns: int = 0,
) -> bytes:
    """The server's reply to a client ``request`` (what chronyd in ``local stratum`` mode sends).

    Args:
        request: the client's packet; its transmit timestamp is echoed as originate, its
            version and poll are copied.
        t2_unix_ns: server clock when the request arrived.
        t3_unix_ns: server clock when the reply leaves.
        stratum: 1..15 for a synchronised server; 0 sends a kiss-o'-death whose code is
            ``ref_id`` (e.g. ``b"RATE"``), 16 means unsynchronised.
        ref_id: reference ID (4 bytes).
        reference_unix_ns: when the server clock was last set; defaults to ``t2 - 1 s``.
        precision: log2 of the server clock's precision in seconds.
        leap: leap indicator (3 = unsynchronised).
        root_delay_ns: round trip to the server's reference.
        root_dispersion_ns: the server's error bound.

    Raises:
        BadReplyError: ``request`` is not a client request.
    """
    req = decode_packet(request)
    if req.mode != MODE_CLIENT:
        raise BadReplyError(f"NTP request has mode {req.mode}, expected {MODE_CLIENT} (client)")
    ref = t2_unix_ns - _NS if reference_unix_ns is None else reference_unix_ns
    return encode_packet(NtpPacket(
        leap=leap, version=req.version or NTP_VERSION, mode=MODE_SERVER, stratum=stratum,
        poll=req.poll, precision=precision, root_delay=ns_to_ntp_short(root_delay_ns),
        root_dispersion=ns_to_ntp_short(root_dispersion_ns), ref_id=ref_id,
        reference_ts=unix_ns_to_ntp(ref), originate_ts=req.transmit_ts,
        receive_ts=unix_ns_to_ntp(t2_unix_ns), transmit_ts=unix_ns_to_ntp(t3_unix_ns)))


def offset_delay(t1: int, t2: int, t3: int, t4: int) -> tuple[int, int]:
    """``(offset_ns, delay_ns)`` from the four timestamps (NTPv4 §8).

    ``offset = ((t2 - t1) + (t3 - t4)) / 2``: server minus client, positive when the server
    is ahead. ``delay = (t4 - t1) - (t3 - t2)``: the round trip without the server's hold time.
    """
    return ((t2 - t1) + (t3 - t4)) // 2, (t4 - t1) - (t3 - t2)
