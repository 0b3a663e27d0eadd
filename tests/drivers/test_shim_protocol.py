"""The shim's wire format, keys, cookies and replay window: pure code, no sockets."""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.clock import REMOTE
from youbotloc.drivers.shim import protocol as p
from youbotloc.drivers.shim.protocol import PacketError, PacketType
from youbotloc.errors import ConfigError, ProtocolError
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

KEY = bytes(range(32))
fin = st.floats(-1000.0, 1000.0, allow_nan=False)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
u32 = st.integers(0, (1 << 32) - 1)
u64 = st.integers(0, (1 << 64) - 1)


def _sample(x: float = 1.0, yaw: float = 0.5) -> BaseSample:
    w = WheelState(7, REMOTE, (1, -2, 3, -4), (0.1, 0.2, 0.3, 0.4), (1.0, 2.0, 3.0, 4.0),
                   (0, 0x10000, 0, 0))
    return BaseSample(w, Odometry(7, REMOTE, x, 2.0, yaw, 0.1, 0.2, 0.3))


@given(st.sampled_from(list(PacketType)), u64, u64, st.integers(-(1 << 63), (1 << 63) - 1),
       st.binary(max_size=p.MAX_PAYLOAD), st.binary(min_size=1, max_size=64))
def test_authenticated_codec_round_trip(ptype: PacketType, session: int, seq: int, t: int,
                                        payload: bytes, key: bytes) -> None:
    data = p.encode_packet(key, ptype, session, seq, t, payload)
    assert len(data) == 36 + len(payload) + 16
    assert p.decode_packet(key, data) == p.Packet(ptype, session, seq, t, payload)
    other = key + b"x"
    with pytest.raises(PacketError) as err:
        p.decode_packet(other, data)
    assert err.value.reason == "mac"


@given(st.tuples(i32, i32, i32, i32), st.lists(fin, min_size=14, max_size=14),
       st.tuples(u32, u32, u32, u32), u64)
def test_base_payload_round_trip(ticks: tuple[int, int, int, int], f: list[float],
                                 flags: tuple[int, int, int, int], seq: int) -> None:
    w = WheelState(5, REMOTE, ticks, (f[0], f[1], f[2], f[3]), (f[4], f[5], f[6], f[7]), flags)
    o = Odometry(5, REMOTE, f[8], f[9], f[10], f[11] / 100, f[12] / 100, f[13] / 100)
    s = BaseSample(w, o)
    pkt = p.decode_packet(KEY, p.encode_packet(KEY, PacketType.BASE, 3, seq, 5, p.encode_base(s)))
    assert p.decode_base(pkt) == s


@given(st.lists(st.floats(-6.0, 6.0), min_size=5, max_size=5), st.booleans())
def test_arm_payload_round_trip(q: list[float], cal: bool) -> None:
    j = JointState(5, REMOTE, tuple(q), tuple(q), (0, 1, 2, 3, 0x8000), cal)
    pkt = p.decode_packet(KEY, p.encode_packet(KEY, PacketType.ARM, 1, 1, 5, p.encode_arm(j)))
    assert p.decode_arm(pkt) == j


def test_header_layout_and_tag_are_documented() -> None:
    data = p.encode_packet(KEY, PacketType.HELLO, 0x0102030405060708, 7, -1, b"ab")
    assert data[:4] == b"YBLS" and data[4] == 2 and data[5] == 1 and data[6:8] == b"\0\0"
    assert data[8:16] == bytes(range(1, 9)) and data[16:24] == b"\0" * 7 + b"\x07"
    assert data[24:32] == b"\xff" * 8 and data[32:34] == b"\x00\x02" and data[36:38] == b"ab"
    # the tag, computed independently with hashlib: HMAC-SHA256 over bytes 0..37, 16 bytes
    assert data[38:] == hmac.new(KEY, data[:38], hashlib.sha256).digest()[:16]
    assert len(data) == 54


@given(st.integers(0, 53), st.integers(1, 255))
def test_any_corruption_is_detected(pos: int, delta: int) -> None:
    data = bytearray(p.encode_packet(KEY, PacketType.HELLO, 1, 7, 99, b"ab"))
    data[pos] = (data[pos] + delta) & 0xFF
    with pytest.raises(PacketError):
        p.decode_packet(KEY, bytes(data))


@given(st.binary(max_size=300))
def test_fuzzed_datagrams_never_raise_anything_else(data: bytes) -> None:
    try:
        pkt = p.decode_packet(p.NO_KEY, data)
    except PacketError:
        return
    decoders: tuple[Callable[[p.Packet], object], ...] = (
        p.decode_base, p.decode_arm, p.decode_twist, p.decode_arm_cmd, p.decode_hello)
    for dec in decoders:
        try:
            dec(pkt)
        except PacketError:
            pass


def test_version_mismatch_is_one_clear_line() -> None:
    v1 = b"YBLS\x01\x01" + b"\0" * 30
    with pytest.raises(PacketError) as err:
        p.decode_packet(KEY, v1)
    assert err.value.reason == "version" and "\n" not in str(err.value)
    assert "protocol version 1, this side speaks 2" in str(err.value)
    assert isinstance(err.value, ProtocolError)


@pytest.mark.parametrize(("x", "yaw", "reason"), [
    (float("nan"), 0.0, "nonfinite"), (float("inf"), 0.0, "nonfinite"),
    (1e300, 0.0, "absurd"), (0.0, float("-inf"), "nonfinite"), (-2e6, 0.0, "absurd")])
def test_base_decode_rejects_non_finite_and_absurd(x: float, yaw: float, reason: str) -> None:
    pkt = p.Packet(PacketType.BASE, 1, 1, 0, p.encode_base(_sample(x, yaw)))
    with pytest.raises(PacketError) as err:
        p.decode_base(pkt)
    assert err.value.reason == reason


@pytest.mark.parametrize(("n", "reason"), [(0, "arm_joints"), (7, "arm_joints"),
                                           (4, "arm_joints")])
def test_arm_decode_wants_five_joints(n: int, reason: str) -> None:
    j = JointState(1, REMOTE, (0.1,) * n, (0.0,) * n, (0,) * n, True)
    with pytest.raises(PacketError) as err:
        p.decode_arm(p.Packet(PacketType.ARM, 1, 1, 1, p.encode_arm(j)))
    assert err.value.reason == reason


def test_arm_decode_rejects_nan_joint_and_bad_size() -> None:
    j = JointState(1, REMOTE, (0.1, float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(PacketError, match="not finite") as err:
        p.decode_arm(p.Packet(PacketType.ARM, 1, 1, 1, p.encode_arm(j)))
    assert err.value.reason == "nonfinite"
    with pytest.raises(PacketError) as err:
        p.decode_arm(p.Packet(PacketType.ARM, 1, 1, 1, b"\x05\x01" + b"\0" * 10))
    assert err.value.reason == "payload"


def test_twist_and_arm_cmd_reject_nan_and_absurd() -> None:
    with pytest.raises(PacketError):
        p.decode_twist(p.Packet(5, 0, 0, 0, p.encode_twist(float("nan"), 0, 0)))
    with pytest.raises(PacketError):
        p.decode_twist(p.Packet(5, 0, 0, 0, p.encode_twist(1e300, 0, 0)))
    assert p.decode_arm_cmd(p.Packet(6, 0, 0, 0, p.encode_arm_cmd([1.0, 2.0]))) == (1, 2)


def test_printable_strips_newlines_and_escapes() -> None:
    raw = b"jetson\nINFO shim: client 10.0.0.9 subscribed\x1b[31m\x00\xff"
    out = p.printable(raw)
    assert out == "jetson?INFO shim: client 10.0.0.9 subscribed?[31m??"
    assert p.printable("a" * 500, 10) == "aaaaaaa..."
    cookie, name = p.decode_hello(p.Packet(1, 0, 1, 0, p.encode_hello("x\n\x1b[2J" * 40, None)))
    assert cookie is None and len(name) <= p.MAX_NAME and "\n" not in name and "\x1b" not in name


def test_replay_window_hand_worked() -> None:
    w = p.ReplayWindow(max_jump=100)
    assert w.check(0) == "replay"  # sessions count from 1
    assert w.check(1) is None and w.accept(1) == 0
    assert w.check(1) == "replay"
    assert w.accept(5) == 3  # 2, 3, 4 skipped
    assert w.check(3) is None and w.check(3, ordered=True) == "late"
    assert w.accept(3) == -1 and w.check(3) == "replay"
    assert w.check(5) == "replay" and w.check(4) is None
    assert w.check(106) == "seq_jump" and w.check(105) is None
    w.accept(100)  # slides: 100 - 64 = 36 is the oldest number still in the window
    assert w.check(36) == "replay" and w.check(37) is None and w.check(5) == "replay"
    big = p.ReplayWindow()
    big.accept(10)
    assert big.check(10 + 0x7FFFFFFF) == "seq_jump"
    assert big.check(11) is None


def test_cookies_bind_address_and_expire() -> None:
    now = [100.0]
    jar = p.CookieJar(bucket_s=30.0, secret=b"s" * 32, now=lambda: now[0])
    c = jar.make(("127.0.0.1", 5000))
    assert len(c) == 16 and jar.check(("127.0.0.1", 5000), c)
    assert not jar.check(("127.0.0.1", 5001), c) and not jar.check(("127.0.0.2", 5000), c)
    assert not jar.check(("127.0.0.1", 5000), None) and not jar.check(("127.0.0.1", 5000), b"x")
    now[0] = 125.0  # next bucket: still good
    assert jar.check(("127.0.0.1", 5000), c)
    now[0] = 185.0  # two buckets on: expired
    assert not jar.check(("127.0.0.1", 5000), c)
    other = p.CookieJar(bucket_s=30.0, now=lambda: now[0])  # another shim process
    assert not other.check(("127.0.0.1", 5000), jar.make(("127.0.0.1", 5000)))


def test_keygen_mode_and_no_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "shim.key"
    old = os.umask(0)
    try:
        p.write_key(path)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert len(text.strip()) == 64 and text.endswith("\n")
    key = p.load_key(path)
    assert key == bytes.fromhex(text.strip())
    with pytest.raises(ConfigError, match="never overwritten"):
        p.write_key(path)
    assert p.load_key(path) == key  # untouched
    p.write_key(tmp_path / "other.key")
    assert p.load_key(tmp_path / "other.key") != key


def test_load_key_refuses_unsafe_or_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "shim.key"
    p.write_key(path)
    path.chmod(0o644)
    with pytest.raises(ConfigError, match=r"readable by others \(mode 0644\): chmod 600"):
        p.load_key(path)
    path.chmod(0o640)
    with pytest.raises(ConfigError, match="readable by others"):
        p.load_key(path)
    with pytest.raises(ConfigError, match="youbotloc shim keygen"):
        p.load_key(tmp_path / "missing.key")
    bad = tmp_path / "bad.key"
    bad.write_text("not hex\n")
    bad.chmod(0o600)
    with pytest.raises(ConfigError, match="is not a key"):
        p.load_key(bad)
    short = tmp_path / "short.key"
    short.write_text("ab" * 8)
    short.chmod(0o600)
    with pytest.raises(ConfigError, match="is not a key"):
        p.load_key(short)
    fifo = tmp_path / "fifo.key"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(ConfigError, match="not a regular file"):
        p.load_key(fifo)  # refused, without waiting for a writer
    link = tmp_path / "link.key"
    link.symlink_to(path)
    path.chmod(0o600)
    with pytest.raises(ConfigError):
        p.load_key(link)


def test_payload_sizes_match_the_docs() -> None:
    assert p.BASE_PAYLOAD.size == 144 and p.HEADER.size == 36
    assert struct.calcsize(">BB5d5d5I") == len(p.encode_arm(JointState(0, REMOTE, (0.0,) * 5)))
