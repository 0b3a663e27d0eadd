"""Benchmark: what the shim link's authentication costs, and the reflection it leaves.

1. Codec: BASE datagrams framed and checked per second with the authenticated codec
   (HMAC-SHA256, 16-byte tag) against version 1's framing (CRC-32, no authentication),
   measured back to back in this run; the ratio is the price of the tag.
2. Link: BASE samples per second from a :class:`ShimServer` read as fast as it can go to a
   ``shim`` base plugin over 127.0.0.1, with a key and without (the public no-key tag).
3. Reflection: bytes the shim sends to an address that never completed the handshake, per
   byte of that address's one HELLO, over one second: with a valid tag (one COOKIE back) and
   with a wrong key (nothing back).

Run: ``python bench/shim.py`` (about 10 s); ``--seconds S`` per measurement.
"""

from __future__ import annotations

import argparse
import socket
import struct
import sys
import tempfile
import time
import zlib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import rate
from youbotloc.clock import REMOTE, MonotonicClock
from youbotloc.config import PluginSpec
from youbotloc.drivers.shim import (
    NO_KEY,
    Packet,
    PacketType,
    ShimServer,
    decode_base,
    decode_packet,
    encode_base,
    encode_hello,
    encode_packet,
    load_key,
    write_key,
)
from youbotloc.interfaces import BaseDriver
from youbotloc.registry import DeviceContext, create
from youbotloc.types import BaseSample, Odometry, WheelState

V1_HEADER = struct.Struct(">4sBBHIqHH")


def _sample(t: int, x: float) -> BaseSample:
    w = WheelState(t, REMOTE, (1, -2, 3, -4), (0.1, 0.2, 0.3, 0.4), (1.0, 2.0, 3.0, 4.0))
    return BaseSample(w, Odometry(t, REMOTE, x, 2.0, 0.5, 0.1, 0.2, 0.3))


class _Base(BaseDriver):
    def __init__(self) -> None:
        self.clock = MonotonicClock(name=REMOTE)
        self.n = 0

    def read(self) -> BaseSample:
        self.n += 1
        return _sample(self.clock.now_ns(), float(self.n))


def v1_frame(payload: bytes) -> bytes:
    """Version 1's framing (header and CRC-32), the unauthenticated baseline."""
    body = V1_HEADER.pack(b"YBLS", 1, PacketType.BASE, 0, 7, 123, len(payload), 0) + payload
    return body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def v1_check(data: bytes) -> bytes:
    n = V1_HEADER.unpack_from(data)[6]
    (crc,) = struct.unpack_from(">I", data, V1_HEADER.size + n)
    if zlib.crc32(data[:V1_HEADER.size + n]) & 0xFFFFFFFF != crc:
        raise ValueError("crc")
    return data[V1_HEADER.size:V1_HEADER.size + n]


def codec(key: bytes, seconds: float, *, samples: bool) -> tuple[float, float]:
    """(v1, v2) datagrams framed and checked per second; ``samples``: the BASE payload
    encoded and decoded too (the same code for both)."""
    sample = _sample(1, 1.0)
    payload = encode_base(sample)

    def old() -> None:
        data = v1_check(v1_frame(encode_base(sample) if samples else payload))
        if samples:
            decode_base(Packet(PacketType.BASE, 0, 7, 123, data))

    def new() -> None:
        pkt = decode_packet(key, encode_packet(key, PacketType.BASE, 5, 7, 123,
                                               encode_base(sample) if samples else payload))
        if samples:
            decode_base(pkt)

    return rate(old, seconds), rate(new, seconds)


def link(key_file: Path | None, seconds: float) -> float:
    key = load_key(key_file) if key_file else None
    with ShimServer(_Base(), None, clock=MonotonicClock(name=REMOTE), key=key, port=0,
                    rate_hz=20000.0) as srv:
        params: dict[str, object] = {"port": srv.address[1], "mode": "queue", "queue": 100000,
                                     "hello_interval_s": 0.05}
        if key_file:
            params["key"] = str(key_file)
        base = create("base", PluginSpec("shim", params), DeviceContext(clock=MonotonicClock()))
        with base:
            base.read()
            n0 = base.stats.received  # type: ignore[attr-defined]
            t0 = time.monotonic()
            time.sleep(seconds)
            n1 = base.stats.received  # type: ignore[attr-defined]
            return (n1 - n0) / (time.monotonic() - t0)


def reflection(key: bytes, hello_key: bytes, seconds: float) -> tuple[int, int]:
    """(bytes of the one HELLO, bytes received back within ``seconds``)."""
    with ShimServer(_Base(), None, clock=MonotonicClock(name=REMOTE), key=key, port=0,
                    rate_hz=100.0) as srv, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        hello = encode_packet(hello_key, PacketType.HELLO, 1, 1, 0, encode_hello("youbotloc", None))
        s.sendto(hello, srv.address)
        got = 0
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            s.settimeout(left)
            try:
                got += len(s.recv(4096))
            except TimeoutError:
                break
        return len(hello), got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        key_file = write_key(Path(tmp) / "shim.key")
        key = load_key(key_file)
        for samples in (False, True):
            old, new = codec(key, args.seconds, samples=samples)
            what = "framing + BASE sample codec" if samples else "framing only"
            print(f"codec, {what}: v1 CRC-32 {old:,.0f} datagrams/s, v2 HMAC-SHA256 "
                  f"{new:,.0f}/s (ratio {new / old:.2f})")
        auth = link(key_file, args.seconds)
        plain = link(None, args.seconds)
        print(f"link over 127.0.0.1: {auth:,.0f} samples/s with a key, {plain:,.0f}/s without "
              f"(ratio {auth / plain:.2f})")
        for label, hk in (("valid tag, no cookie", key), ("wrong key", NO_KEY)):
            sent, back = reflection(key, hk, args.seconds)
            print(f"reflection, {label}: {back} bytes back for a {sent}-byte HELLO in "
                  f"{args.seconds:g} s (ratio {back / sent:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
