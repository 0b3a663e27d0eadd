"""Shim wire format, the youBot-PC server and the Jetson-side plugins over 127.0.0.1."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator, Sequence

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.cli import main
from youbotloc.clock import REMOTE, MonotonicClock
from youbotloc.config import PluginSpec
from youbotloc.drivers import shim
from youbotloc.drivers.api import ArmDriver, BaseDriver
from youbotloc.drivers.shim import PacketType, ShimServer
from youbotloc.errors import DeviceTimeoutError, ProtocolError, SafetyError
from youbotloc.registry import DeviceContext, create
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

fin = st.floats(allow_nan=False, allow_infinity=False, width=64)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)
u32 = st.integers(0, (1 << 32) - 1)


def _sample(t: int, x: float) -> BaseSample:
    w = WheelState(t, REMOTE, (1, -2, 3, -4), (0.1, 0.2, 0.3, 0.4), (1.0, 2.0, 3.0, 4.0),
                   (0, 0x10000, 0, 0))
    return BaseSample(w, Odometry(t, REMOTE, x, 2.0, 0.5, 0.1, 0.2, 0.3))


class CountingBase(BaseDriver):
    """A base whose x grows by 1 per read (stands in for any hardware plugin)."""

    def __init__(self, clock: MonotonicClock) -> None:
        self.clock = clock
        self.n = 0
        self.twists: list[tuple[float, float, float]] = []

    def read(self) -> BaseSample:
        self.n += 1
        return _sample(self.clock.now_ns(), float(self.n))

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        if abs(vx) > 1.0:
            raise SafetyError("too fast")
        self.twists.append((vx, vy, wz))


class FixedArm(ArmDriver):
    def __init__(self, clock: MonotonicClock) -> None:
        self.clock = clock
        self.commands: list[tuple[float, ...]] = []

    def read(self) -> JointState:
        return JointState(self.clock.now_ns(), REMOTE, (0.1, 0.2, -0.3, 0.4, 0.5),
                          (0.0,) * 5, (0, 0, 0, 0, 0x8000), True)

    def command_positions(self, q: Sequence[float]) -> None:
        self.commands.append(tuple(q))


@given(st.tuples(i32, i32, i32, i32), st.lists(fin, min_size=14, max_size=14),
       st.tuples(u32, u32, u32, u32), st.integers(-(1 << 63), (1 << 63) - 1), u32)
def test_base_round_trip(ticks: tuple[int, ...], f: list[float], flags: tuple[int, ...],
                         t: int, seq: int) -> None:
    w = WheelState(t, REMOTE, ticks, tuple(f[0:4]), tuple(f[4:8]), flags)  # type: ignore[arg-type]
    s = BaseSample(w, Odometry(t, REMOTE, *f[8:14]))
    pkt = shim.decode_packet(shim.encode_packet(PacketType.BASE, seq, t, shim.encode_base(s)))
    assert (pkt.type, pkt.seq, pkt.t_ns) == (PacketType.BASE, seq, t)
    assert shim.decode_base(pkt) == s


@given(st.lists(fin, min_size=1, max_size=8), st.booleans())
def test_arm_round_trip(q: list[float], cal: bool) -> None:
    j = JointState(5, REMOTE, tuple(q), tuple(q), tuple(range(len(q))), cal)
    pkt = shim.decode_packet(shim.encode_packet(PacketType.ARM, 1, 5, shim.encode_arm(j)))
    assert shim.decode_arm(pkt) == j


def test_header_layout_is_documented() -> None:
    data = shim.encode_packet(PacketType.HELLO, 7, -1, b"ab")
    assert data[:4] == b"YBLS" and data[4] == 1 and data[5] == 1
    assert data[8:12] == b"\x00\x00\x00\x07" and data[12:20] == b"\xff" * 8
    assert data[20:22] == b"\x00\x02" and data[24:26] == b"ab" and len(data) == 30


@given(st.binary(max_size=200))
def test_fuzzed_datagrams_never_raise_anything_else(data: bytes) -> None:
    try:
        pkt = shim.decode_packet(data)
    except ProtocolError:
        return
    for dec in (shim.decode_base, shim.decode_arm, shim.decode_twist, shim.decode_arm_cmd):
        try:
            dec(pkt)  # type: ignore[operator]
        except ProtocolError:
            pass


@given(st.integers(0, 29), st.integers(1, 255))
def test_any_corruption_is_detected(pos: int, delta: int) -> None:
    data = bytearray(shim.encode_packet(PacketType.HELLO, 7, 99, b"ab"))
    data[pos] = (data[pos] + delta) & 0xFF
    with pytest.raises(ProtocolError):
        shim.decode_packet(bytes(data))


def test_twist_and_arm_cmd_reject_nan() -> None:
    with pytest.raises(ProtocolError):
        shim.decode_twist(shim.Packet(5, 0, 0, shim.encode_twist(float("nan"), 0, 0)))
    assert shim.decode_arm_cmd(shim.Packet(6, 0, 0, shim.encode_arm_cmd([1.0, 2.0]))) == (1, 2)


FAST = {"hello_interval_s": 0.05, "read_timeout_s": 0.5, "gap_s": 0.2}


@pytest.fixture
def clock() -> MonotonicClock:
    return MonotonicClock(name=REMOTE)


@pytest.fixture
def server(clock: MonotonicClock) -> Iterator[ShimServer]:
    srv = ShimServer(CountingBase(clock), FixedArm(clock), clock=clock, port=0, rate_hz=200,
                     arm_rate_hz=50, subscriber_timeout_s=1.0, allow_commands=True)
    with srv:
        yield srv


def _plugins(port: int, **extra: object) -> tuple[BaseDriver, ArmDriver]:
    ctx = DeviceContext(clock=MonotonicClock())
    params = {"port": port, **FAST, **extra}
    return (create("base", PluginSpec("shim", params), ctx),
            create("arm", PluginSpec("shim", params), ctx))


def test_latest_mode_skips_to_the_newest(server: ShimServer) -> None:
    base, _ = _plugins(server.address[1])
    with base:
        a = base.read()
        time.sleep(0.2)  # ~40 samples arrive meanwhile
        b = base.read()
        assert b.odometry.x > a.odometry.x + 5
        assert base.stats.skipped >= 5  # type: ignore[attr-defined]


def test_stream_base_and_arm(server: ShimServer) -> None:
    base, arm = _plugins(server.address[1], mode="queue")
    assert base.link is arm.link  # type: ignore[attr-defined]
    with base, arm:
        s1, s2, s3 = base.read(), base.read(), base.read()
        assert s1.clock == REMOTE and s1.odometry.clock == REMOTE
        assert s2.odometry.x == s1.odometry.x + 1 and s3.t_ns > s2.t_ns > s1.t_ns
        assert s1.wheels.error_flags == (0, 0x10000, 0, 0)
        j = arm.read()
        assert j.position_rad[2] == pytest.approx(-0.3) and j.calibrated and j.clock == REMOTE
        base.set_velocity(0.2, 0.0, 0.1)
        arm.command_positions([0.0, 0.1, -0.1, 0.2, 0.0])
        deadline = time.monotonic() + 2
        while (server.stats.commands < 2) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.base.twists == [(0.2, 0.0, 0.1)]  # type: ignore[union-attr]
        assert server.arm.commands == [(0.0, 0.1, -0.1, 0.2, 0.0)]  # type: ignore[union-attr]
        base.set_velocity(5.0, 0.0, 0.0)  # refused on the youBot PC, reported back
        deadline = time.monotonic() + 2
        while "too fast" not in base.stats.last_status and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.01)
        assert "command refused: too fast" in base.stats.last_status  # type: ignore[attr-defined]
        with pytest.raises(SafetyError):
            arm.command_positions([0.0, 1.0])
        assert server.stats.subscribers == 1
    assert server.stats.bad == 0


def test_commands_refused_unless_allowed(clock: MonotonicClock) -> None:
    with ShimServer(CountingBase(clock), None, clock=clock, port=0) as srv:
        base, _ = _plugins(srv.address[1])
        with base:
            base.read()
            base.set_velocity(0.1, 0.0, 0.0)
            deadline = time.monotonic() + 2
            while srv.stats.refused_commands == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert srv.stats.refused_commands == 1 and srv.base.twists == []  # type: ignore[union-attr]


def test_malformed_packets_to_server_are_counted(server: ShimServer) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for junk in (b"hello", b"YBLS" + b"\x00" * 30, shim.encode_packet(99, 0, 0)):
            sock.sendto(junk, server.address)
        deadline = time.monotonic() + 2
        while server.stats.bad < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.stats.bad == 3 and server.stats.subscribers == 0
    finally:
        sock.close()


def test_malformed_and_foreign_packets_to_client_are_dropped() -> None:
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(2.0)
    try:
        base, _ = _plugins(fake.getsockname()[1], mode="queue")
        with base:
            data, addr = fake.recvfrom(2048)
            assert shim.decode_packet(data).type == PacketType.HELLO
            good = shim.encode_packet(PacketType.BASE, 0, 123, shim.encode_base(_sample(123, 1)))
            bad_crc = good[:-1] + bytes([good[-1] ^ 1])
            v2 = bytearray(good)
            v2[4] = 2
            for d in (b"junk", bad_crc, bytes(v2), shim.encode_packet(PacketType.BASE, 1, 0, b"x"),
                      good):
                fake.sendto(d, addr)
            s = base.read()
            assert s.t_ns == 123 and s.odometry.x == 1.0
            assert base.stats.bad == 4  # type: ignore[attr-defined]
            fake.sendto(good, addr)  # duplicate sequence number: dropped
            fake.sendto(shim.encode_packet(PacketType.BASE, 5, 456,
                                           shim.encode_base(_sample(456, 2))), addr)
            assert base.read().t_ns == 456
            assert base.stats.lost == 4  # type: ignore[attr-defined]
    finally:
        fake.close()


def test_link_drop_and_restart_of_either_side(clock: MonotonicClock) -> None:
    srv = ShimServer(CountingBase(clock), None, clock=clock, port=0, rate_hz=200).start()
    port = srv.address[1]
    base, _ = _plugins(port)
    with base:
        base.read()
        srv.stop()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match=f"no base sample from shim 127.0.0.1:{port}"):
            while True:
                base.read()
        assert time.monotonic() - t0 < 3.0
        srv = ShimServer(CountingBase(clock), None, clock=clock, port=port, rate_hz=200).start()
        try:
            s = base.read()  # the client keeps saying hello: the restarted shim streams again
            assert s.odometry.x >= 1
            st_ = base.stats  # type: ignore[attr-defined]
            assert st_.drops == 1 and len(st_.gaps) == 1
            assert st_.gaps[0][1] - st_.gaps[0][0] > 100_000_000
        finally:
            srv.stop()
    # the Jetson side restarts: a new client gets samples from the same server
    srv = ShimServer(CountingBase(clock), None, clock=clock, port=port, rate_hz=200).start()
    try:
        for _ in range(2):
            base, _ = _plugins(port)
            with base:
                assert base.read().clock == REMOTE
    finally:
        srv.stop()


def test_bind_conflict_is_clear(server: ShimServer, clock: MonotonicClock) -> None:
    with pytest.raises(Exception, match=f"shim cannot bind 127.0.0.1:{server.address[1]}"):
        ShimServer(None, None, clock=clock, port=server.address[1]).start()


def test_cli_shim_streams_sim_base(capsys: pytest.CaptureFixture[str]) -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    rc: list[int] = []
    th = threading.Thread(target=lambda: rc.append(main(
        ["shim", "--port", str(port), "--no-ntp", "--duration", "1.5", "--rate", "50"])))
    th.start()
    try:
        base, arm = _plugins(port, read_timeout_s=3.0)
        with base, arm:
            s = base.read()
            assert s.clock == REMOTE
            assert len(arm.read().position_rad) == 5
    finally:
        th.join(10)
    assert rc == [0]
    assert "streaming sim base and sim arm on 127.0.0.1:" in capsys.readouterr().out


def test_cli_shim_refuses_a_shim_base(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("base:\n  plugin: shim\n")
    assert main(["-c", str(cfg), "shim", "--duration", "0.1"]) == 2
