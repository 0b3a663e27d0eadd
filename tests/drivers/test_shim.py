"""The shim server and the Jetson-side plugins over 127.0.0.1: the authenticated link."""

from __future__ import annotations

import itertools
import logging
import socket
import stat
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import cast

import pytest

from tests.fakes.shim_peer import FakeClient, FakeShim
from tests.fakes.waiting import wait_until
from youbotloc.cli import main
from youbotloc.clock import REMOTE, MonotonicClock
from youbotloc.config import PluginSpec
from youbotloc.drivers.shim import (
    PacketType,
    ShimArm,
    ShimBase,
    ShimServer,
    encode_arm,
    encode_base,
    encode_hello,
    encode_packet,
    encode_twist,
    load_key,
    write_key,
)
from youbotloc.errors import ConfigError, DeviceIOError, DeviceTimeoutError, SafetyError
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.registry import DeviceContext, create
from youbotloc.types import BaseSample, JointState, Odometry, WheelState


def _sample(t: int, x: float) -> BaseSample:
    w = WheelState(t, REMOTE, (1, -2, 3, -4), (0.1, 0.2, 0.3, 0.4), (1.0, 2.0, 3.0, 4.0),
                   (0, 0x10000, 0, 0))
    return BaseSample(w, Odometry(t, REMOTE, x, 2.0, 0.5, 0.1, 0.2, 0.3))


def _joints(t: int, n: int = 5) -> JointState:
    return JointState(t, REMOTE, (0.1,) * n, (0.0,) * n, (0,) * n, True)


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


FAST = {"hello_interval_s": 0.05, "read_timeout_s": 0.5, "gap_s": 0.2}


@pytest.fixture
def clock() -> MonotonicClock:
    return MonotonicClock(name=REMOTE)


@pytest.fixture
def key_path(tmp_path: Path) -> Path:
    return write_key(tmp_path / "shim.key")


@pytest.fixture
def key(key_path: Path) -> bytes:
    return load_key(key_path)


@pytest.fixture
def server(clock: MonotonicClock, key: bytes) -> Iterator[ShimServer]:
    srv = ShimServer(CountingBase(clock), FixedArm(clock), clock=clock, key=key, port=0,
                     rate_hz=200, arm_rate_hz=50, subscriber_timeout_s=1.0,
                     allow_commands=True)
    with srv:
        yield srv


def _plugins(port: int, key_file: Path | None, **extra: object) -> tuple[ShimBase, ShimArm]:
    ctx = DeviceContext(clock=MonotonicClock())
    params: dict[str, object] = {"port": port, **FAST, **extra}
    if key_file is not None:
        params["key"] = str(key_file)
    return (cast(ShimBase, create("base", PluginSpec("shim", params), ctx)),
            cast(ShimArm, create("arm", PluginSpec("shim", params), ctx)))


def _hw_base(srv: ShimServer) -> CountingBase:
    """The server's base, the :class:`CountingBase` the test gave it."""
    assert isinstance(srv.base, CountingBase)
    return srv.base


def _hw_arm(srv: ShimServer) -> FixedArm:
    assert isinstance(srv.arm, FixedArm)
    return srv.arm


# -- the authenticated link end to end ------------------------------------------------------

def test_authenticated_round_trip(server: ShimServer, key_path: Path) -> None:
    base, arm = _plugins(server.address[1], key_path, mode="queue")
    assert base.link is arm.link
    with base, arm:
        s1, s2, s3 = base.read(), base.read(), base.read()
        assert s1.clock == REMOTE and s1.odometry.clock == REMOTE
        assert s2.odometry.x == s1.odometry.x + 1 and s3.t_ns > s2.t_ns > s1.t_ns
        assert s1.wheels.error_flags == (0, 0x10000, 0, 0)
        j = arm.read()
        assert j.position_rad[2] == pytest.approx(-0.3) and j.calibrated and j.clock == REMOTE
        base.set_velocity(0.2, 0.0, 0.1)
        arm.command_positions([0.0, 0.1, -0.1, 0.2, 0.0])
        assert wait_until(lambda: server.stats.commands >= 2)
        assert _hw_base(server).twists == [(0.2, 0.0, 0.1)]
        assert _hw_arm(server).commands == [(0.0, 0.1, -0.1, 0.2, 0.0)]
        base.set_velocity(5.0, 0.0, 0.0)  # refused on the youBot PC, reported back
        assert wait_until(lambda: "too fast" in base.stats.last_status)
        assert "command refused: too fast" in base.stats.last_status
        with pytest.raises(SafetyError):
            arm.command_positions([0.0, 1.0])
        assert server.stats.subscribers == 1
        assert base.describe()["authenticated"] is True
        assert base.describe()["stats"]["received"] > 0
    assert server.stats.bad == 0 and base.stats.bad == 0


def test_latest_mode_skips_to_the_newest(server: ShimServer, key_path: Path) -> None:
    base, _ = _plugins(server.address[1], key_path)
    with base:
        a = base.read()
        assert wait_until(lambda: base.stats.received > 40)
        b = base.read()
        assert b.odometry.x > a.odometry.x + 5
        assert base.stats.skipped >= 5


def test_wrong_key_is_rejected_and_counted(server: ShimServer, tmp_path: Path) -> None:
    other = write_key(tmp_path / "other.key")
    base, _ = _plugins(server.address[1], other)
    with base:
        with pytest.raises(DeviceTimeoutError, match="the same key file") as err:
            base.read()
    assert "\n" not in str(err.value)
    assert server.stats.rejected.get("mac", 0) >= 2
    assert server.stats.subscribers == 0 and server.stats.cookies_sent == 0
    assert server.stats.base_sent > 0 and base.stats.received == 0


def test_keyless_client_gets_nothing_from_a_keyed_shim(server: ShimServer) -> None:
    with FakeClient(server.address) as c:  # the public no-key tag
        c.hello()
        assert c.recv(0.3) is None  # not even a cookie: no reflection at all
    assert server.stats.rejected.get("mac") == 1 and server.stats.cookies_sent == 0


def test_a_cookie_before_any_stream(server: ShimServer, key: bytes) -> None:
    with FakeClient(server.address, key) as c:
        request = c.hello()
        got = c.recv(1.0)
        assert got is not None
        reply = got[0]
        assert len(reply) <= len(request)  # no amplification
        assert c.recv(0.3) is None  # one reply, nothing streamed to an unverified address
        # a stale or forged cookie is answered with a cookie again, never with samples
        c.cookie = b"\x01" * 16
        c.hello()
        pkt = c.recv_packet(1.0)
        assert pkt is not None and pkt.type == PacketType.COOKIE
        c.cookie = None
        first = c.subscribe()
        assert first.type in (PacketType.BASE, PacketType.ARM) and first.seq == 1
    assert server.stats.cookies_sent == 3


def test_replayed_twist_is_not_obeyed(server: ShimServer, key: bytes) -> None:
    with FakeClient(server.address, key) as c:
        c.subscribe()
        twist = c.send(PacketType.TWIST, encode_twist(0.1, 0.0, 0.0))
        assert wait_until(lambda: server.stats.commands == 1)
        for _ in range(20):
            c.sock.sendto(twist, server.address)
        # an unseen but older number is a stale command: refused too
        assert c.seq == 2  # HELLO 1, TWIST 2
        c.send(PacketType.TWIST, encode_twist(0.3, 0.0, 0.0), seq=7)
        c.send(PacketType.TWIST, encode_twist(0.2, 0.0, 0.0), seq=5)
        assert wait_until(lambda: server.stats.rejected.get("late") == 1)
        assert wait_until(lambda: server.stats.rejected.get("replay") == 20)
    assert _hw_base(server).twists == [(0.1, 0.0, 0.0), (0.3, 0.0, 0.0)]
    assert server.stats.commands == 2 and server.stats.refused_commands == 21


def test_an_ended_session_cannot_be_replayed_back(clock: MonotonicClock, key: bytes) -> None:
    """A captured HELLO (with its cookie, within the cookie's lifetime) replayed after the
    client left brings no stream back to that address."""
    with ShimServer(CountingBase(clock), None, clock=clock, key=key, port=0, rate_hz=100,
                    subscriber_timeout_s=0.2) as srv, FakeClient(srv.address, key) as c:
        c.subscribe()
        c.seq -= 1
        hello = c.hello()  # the HELLO that subscribed it, byte for byte
        assert wait_until(lambda: srv.stats.subscribers == 0, 3.0)  # went silent: forgotten
        while c.recv(0.05) is not None:
            pass
        c.sock.sendto(hello, srv.address)
        assert wait_until(lambda: srv.stats.rejected.get("replay") == 2)
        assert c.recv(0.3) is None and srv.stats.subscribers == 0


def test_commands_only_from_the_subscribed_session(server: ShimServer, key: bytes) -> None:
    with FakeClient(server.address, key) as c, FakeClient(server.address, key) as spy:
        c.subscribe()
        spy.session = c.session  # knows the key and the session, not the address
        spy.send(PacketType.TWIST, encode_twist(0.1, 0.0, 0.0), seq=50)
        c.sock.sendto(encode_packet(key, PacketType.TWIST, c.session + 1, 60, 0,
                                    encode_twist(0.1, 0.0, 0.0)), server.address)
        assert wait_until(lambda: server.stats.rejected.get("session") == 2)
    assert _hw_base(server).twists == []


def test_commands_refused_unless_allowed(clock: MonotonicClock, key: bytes,
                                         key_path: Path) -> None:
    with ShimServer(CountingBase(clock), None, clock=clock, key=key, port=0) as srv:
        base, _ = _plugins(srv.address[1], key_path)
        with base:
            base.read()
            for _ in range(50):  # a flood of refused commands draws one STATUS per second
                base.set_velocity(0.1, 0.0, 0.0)
            assert wait_until(lambda: srv.stats.refused_commands == 50)
            assert wait_until(lambda: "commands are disabled" in base.stats.last_status)
            assert _hw_base(srv).twists == []
        assert base.stats.status_suppressed == 0


def test_no_key_means_no_commands(clock: MonotonicClock) -> None:
    with pytest.raises(SafetyError, match="youbotloc shim keygen"):
        ShimServer(CountingBase(clock), None, clock=clock, port=0, allow_commands=True)


def test_keyless_link_streams_integrity_only(clock: MonotonicClock) -> None:
    with ShimServer(CountingBase(clock), None, clock=clock, port=0, rate_hz=200) as srv:
        base, _ = _plugins(srv.address[1], None)
        with base:
            assert base.read().clock == REMOTE
            assert base.describe()["authenticated"] is False
            base.set_velocity(0.1, 0.0, 0.0)
            assert wait_until(lambda: srv.stats.refused_commands == 1)
        assert _hw_base(srv).twists == []


def test_slots_evict_the_stalest_and_log_each_refusal_once(
        clock: MonotonicClock, key: bytes, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="youbotloc.drivers.shim.server")
    srv = ShimServer(CountingBase(clock), None, clock=clock, key=key, port=0, rate_hz=100,
                     max_subscribers=2, evict_after_s=0.3, subscriber_timeout_s=5.0)
    with srv, FakeClient(srv.address, key, "a") as a, FakeClient(srv.address, key, "b") as b, \
            FakeClient(srv.address, key, "c") as c:
        a.subscribe()
        b.subscribe()
        c.hello()
        cookie = c.recv_packet(1.0)
        assert cookie is not None and cookie.type == PacketType.COOKIE
        c.cookie, c.session, c.seq = cookie.payload, c.session + 1, 0
        for _ in range(5):  # a and b stay live; c keeps asking
            a.hello()
            b.hello()
            c.hello()
            time.sleep(0.02)
        assert wait_until(lambda: srv.stats.refused_subscribers == 5)
        refusals = [r for r in caplog.records if "refusing" in r.getMessage()]
        assert len(refusals) == 1 and "slots full" in refusals[0].getMessage()
        told = c.recv_packet(0.5, skip=(PacketType.COOKIE,))  # why, not silence
        assert told is not None and told.type == PacketType.STATUS
        assert told.payload == b"slots full: 2"
        time.sleep(0.35)  # a and b go quiet: the stalest gives its slot to c
        b.hello()
        c.hello()
        assert wait_until(lambda: srv.stats.evicted == 1)
        assert c.recv_packet(1.0) is not None and srv.stats.subscribers == 2


def test_a_client_refused_for_full_slots_is_told_so_not_to_check_its_key(
        clock: MonotonicClock, key: bytes, key_path: Path) -> None:
    srv = ShimServer(CountingBase(clock), None, clock=clock, key=key, port=0, rate_hz=100,
                     max_subscribers=1, evict_after_s=30.0, subscriber_timeout_s=30.0)
    with srv, FakeClient(srv.address, key, "first") as first:
        first.subscribe()
        base, _ = _plugins(srv.address[1], key_path)
        with base:
            with pytest.raises(DeviceTimeoutError) as err:
                base.read()
        msg = str(err.value)
        assert "subscriber slots are taken" in msg and "the key is right" in msg, msg
        assert "same key file" not in msg and "\n" not in msg
        with pytest.raises(DeviceTimeoutError, match="1 subscriber slots"):
            base.link.probe(0.5)
        assert srv.stats.refused_subscribers >= 1


def test_client_names_are_sanitised_before_logging(server: ShimServer, key: bytes,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="youbotloc.drivers.shim.server")
    evil = "jetson\nERROR youbotloc: base fault\x1b[2J\x1b[31m" + "x" * 300
    with FakeClient(server.address, key, evil) as c:
        c.subscribe()
    lines = [r.getMessage() for r in caplog.records if "subscribed" in r.getMessage()]
    assert len(lines) == 1
    assert "\n" not in lines[0] and "\x1b" not in lines[0] and len(lines[0]) < 150
    assert "jetson?ERROR youbotloc: base fault?[2J?[31m" in lines[0]


def test_old_protocol_version_is_named_once(server: ShimServer,
                                            caplog: pytest.LogCaptureFixture) -> None:
    v1_hello = b"YBLS\x01\x01\x00\x00" + b"\0" * 16 + b"youbotloc" + b"\0" * 4
    with FakeClient(server.address) as c:
        for _ in range(5):
            c.sock.sendto(v1_hello, server.address)
        assert wait_until(lambda: server.stats.rejected.get("version") == 5)
        assert c.recv(0.1) is None
    lines = [r.getMessage() for r in caplog.records if "protocol version 1" in r.getMessage()]
    assert len(lines) == 1 and "same youbotloc" in lines[0]


# -- hostile datagrams at the Jetson side (a hand-driven shim) ------------------------------

@pytest.fixture
def fake_shim(key: bytes) -> Iterator[FakeShim]:
    with FakeShim(key) as f:
        yield f


def _linked(fake: FakeShim, key_path: Path, **extra: object) -> ShimBase:
    base, _ = _plugins(fake.address[1], key_path, mode="queue", **extra)
    return base


def test_spoofed_and_jumping_sequence_numbers(fake_shim: FakeShim, key: bytes,
                                              key_path: Path) -> None:
    base = _linked(fake_shim, key_path)
    with base:
        fake_shim.accept()
        fake_shim.send(PacketType.BASE, encode_base(_sample(10, 1.0)), t_ns=10)
        assert base.read().odometry.x == 1.0
        last = fake_shim.seq
        # a spoofer without the key: seq = last + 0x7FFFFFFF and x = 42
        fake_shim.send(PacketType.BASE, encode_base(_sample(11, 42.0)), seq=last + 0x7FFFFFFF,
                       key=b"guess" * 4, t_ns=11)
        # the real shim, authenticated, but an implausible jump: bounded, refused
        fake_shim.send(PacketType.BASE, encode_base(_sample(12, 43.0)), seq=last + 0x7FFFFFFF,
                       t_ns=12)
        # an old sample replayed, and one of another session
        replay = fake_shim.send(PacketType.BASE, encode_base(_sample(13, 2.0)), t_ns=13)
        fake_shim.send_raw(replay)
        fake_shim.send(PacketType.BASE, encode_base(_sample(14, 44.0)),
                       session=fake_shim.session ^ 1, t_ns=14)
        fake_shim.send(PacketType.BASE, encode_base(_sample(15, 3.0)), t_ns=15)
        assert [base.read().odometry.x, base.read().odometry.x] == [2.0, 3.0]
        st = base.stats
        assert st.rejected == {"mac": 1, "seq_jump": 1, "replay": 1, "session": 1}
        # the other-session datagram used number 4 of this one: counted lost (hand-worked)
        assert st.bad == 4 and st.lost == 1


def test_malformed_arm_packets_are_counted_not_fatal(fake_shim: FakeShim,
                                                     key_path: Path) -> None:
    base, arm = _plugins(fake_shim.address[1], key_path, mode="queue")
    with base, arm:
        fake_shim.accept()
        fake_shim.send(PacketType.ARM, encode_arm(_joints(1, 0)), t_ns=1)
        fake_shim.send(PacketType.ARM, encode_arm(_joints(2, 7)), t_ns=2)
        fake_shim.send(PacketType.ARM, b"\x05\x01", t_ns=3)
        fake_shim.send(PacketType.ARM, encode_arm(_joints(4, 5)), t_ns=4)
        j = arm.read()
        assert j.t_ns == 4 and len(j.position_rad) == 5
        assert arm.stats.rejected == {"arm_joints": 2, "payload": 1}


def test_non_finite_and_absurd_odometry_rejected(fake_shim: FakeShim, key_path: Path) -> None:
    base = _linked(fake_shim, key_path)
    with base:
        fake_shim.accept()
        for i, x in enumerate((float("nan"), 1e300, float("inf"), -1e300)):
            fake_shim.send(PacketType.BASE, encode_base(_sample(i, x)), t_ns=i)
        fake_shim.send(PacketType.BASE, encode_base(_sample(9, 0.5)), t_ns=9)
        s = base.read()
        assert s.t_ns == 9 and s.odometry.x == 0.5
        assert base.stats.rejected == {"nonfinite": 2, "absurd": 2}
        assert base.describe()["stats"]["rejected"] == {"nonfinite": 2, "absurd": 2}
        with pytest.raises(DeviceTimeoutError):
            base.read()  # nothing bad was queued


def test_status_flood_is_rate_limited(fake_shim: FakeShim, key_path: Path,
                                      caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="youbotloc.drivers.shim.client")
    base = _linked(fake_shim, key_path)
    with base:
        fake_shim.accept()
        for i in range(1000):
            fake_shim.send(PacketType.STATUS, f"read failed {i}\n\x1b[31mFAKE".encode())
            if i % 50 == 0:
                time.sleep(0.002)  # let the receiver keep up (the kernel drops the rest)
        fake_shim.send(PacketType.BASE, encode_base(_sample(5, 1.0)), t_ns=5)
        base.read()
        st = base.stats
    lines = [r.getMessage() for r in caplog.records if "read failed" in r.getMessage()]
    assert st.received > 200
    assert len(lines) == 1 and "\n" not in lines[0] and "\x1b" not in lines[0]
    assert st.status_suppressed == st.received - 1 - len(lines)  # all STATUS but one, unlogged
    assert st.last_status.startswith("read failed ") and "\n" not in st.last_status


def test_version_mismatch_is_named_in_the_read_error(fake_shim: FakeShim,
                                                     key_path: Path) -> None:
    base = _linked(fake_shim, key_path)
    with base:
        got = fake_shim.recv(2.0)
        assert got is not None
        fake_shim.sock.sendto(b"YBLS\x01\x02" + b"\0" * 30, got[1])
        with pytest.raises(DeviceTimeoutError, match="speaks protocol version 1, this side "
                                                     "speaks 2"):
            base.read()


def test_link_drop_and_restart_of_either_side(clock: MonotonicClock, key: bytes,
                                              key_path: Path) -> None:
    srv = ShimServer(CountingBase(clock), None, clock=clock, key=key, port=0,
                     rate_hz=200).start()
    port = srv.address[1]
    base, _ = _plugins(port, key_path)
    with base:
        base.read()
        srv.stop()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match=f"no base sample from shim 127.0.0.1:{port}"):
            while True:
                base.read()
        assert time.monotonic() - t0 < 3.0
        srv = ShimServer(CountingBase(clock), None, clock=clock, key=key, port=port,
                         rate_hz=200).start()
        try:
            s = base.read()  # the client keeps saying hello: the restarted shim streams again
            assert s.odometry.x >= 1
            st_ = base.stats
            assert st_.drops == 1 and len(st_.gaps) == 1
            assert st_.gaps[0][1] - st_.gaps[0][0] > 100_000_000
        finally:
            srv.stop()
    # the Jetson side restarts: a new client gets samples from the same server
    srv = ShimServer(CountingBase(clock), None, clock=clock, key=key, port=port,
                     rate_hz=200).start()
    try:
        for _ in range(2):
            base, _ = _plugins(port, key_path)
            with base:
                assert base.read().clock == REMOTE
    finally:
        srv.stop()


def test_link_drop_without_bye_resubscribes(clock: MonotonicClock, key: bytes,
                                            key_path: Path) -> None:
    """The shim pauses longer than gap_s (no BYE): the link starts a new session and the
    stream goes on, without the new session's numbers looking old."""
    class PausingBase(CountingBase):
        pause_until = 0.0

        def read(self) -> BaseSample:
            while time.monotonic() < self.pause_until:
                time.sleep(0.01)
            return super().read()

    hw = PausingBase(clock)
    with ShimServer(hw, None, clock=clock, key=key, port=0, rate_hz=200) as srv:
        base, _ = _plugins(srv.address[1], key_path)
        with base:
            base.read()
            sessions = base.stats.sessions
            hw.pause_until = time.monotonic() + 0.4
            time.sleep(0.45)
            assert wait_until(lambda: base.stats.drops == 1)
            x = base.read().odometry.x
            assert base.read().odometry.x > x
            assert base.stats.sessions > sessions


def test_doctor_checks_the_key(server: ShimServer, key_path: Path, tmp_path: Path) -> None:
    from youbotloc.config import loads_config
    from youbotloc.drivers.shim import ShimBase

    def check(key_file: Path) -> tuple[str, str]:
        cfg = loads_config(f"base:\n  plugin: shim\n  params: {{port: {server.address[1]}, "
                           f"key: {key_file}}}\n")
        (c,) = ShimBase.doctor_checks("base", cfg.base, cfg)
        return c.status, c.detail

    assert check(key_path) == ("ok", "streaming (authenticated)")
    status, detail = check(write_key(tmp_path / "other.key"))
    assert status == "fail" and "the same key file" in detail


def test_bind_conflict_is_clear(server: ShimServer, clock: MonotonicClock) -> None:
    with pytest.raises(DeviceIOError, match=f"shim cannot bind 127.0.0.1:{server.address[1]}"):
        ShimServer(None, None, clock=clock, port=server.address[1]).start()


def test_bad_key_in_plugin_params_is_a_config_error(tmp_path: Path) -> None:
    key_file = write_key(tmp_path / "k")
    key_file.chmod(0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        _plugins(47999, key_file)


# -- the command line -----------------------------------------------------------------------

def test_cli_keygen(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "shim.key"
    assert main(["shim", "keygen", "--out", str(out)]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and len(load_key(out)) == 32
    assert "mode 0600" in capsys.readouterr().out
    before = out.read_bytes()
    assert main(["shim", "keygen", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "never overwritten" in err and len(err.splitlines()) == 1
    assert out.read_bytes() == before


def test_cli_refuses_commands_without_a_key(capsys: pytest.CaptureFixture[str],
                                            caplog: pytest.LogCaptureFixture) -> None:
    assert main(["shim", "--allow-commands", "--no-ntp", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "youbotloc shim keygen --out" in err
    # every interface: a warning first, then the same refusal (nothing is bound)
    caplog.set_level(logging.WARNING, logger="youbotloc.cli.shim")
    assert main(["shim", "--bind", "0.0.0.0", "--allow-commands", "--no-ntp"]) == 2
    assert "--allow-commands needs a key" in capsys.readouterr().err
    warnings = [r.getMessage() for r in caplog.records if r.name == "youbotloc.cli.shim"]
    assert len(warnings) == 1 and "binding 0.0.0.0 listens on every interface" in warnings[0]


def test_cli_refuses_an_unsafe_key_file(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    key_file = write_key(tmp_path / "k")
    key_file.chmod(0o604)
    assert main(["shim", "--key", str(key_file), "--no-ntp", "--duration", "0.1"]) == 2
    assert "readable by others" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _run_cli(argv: list[str], rc: list[int]) -> None:
    rc.append(main(argv))


def _start_cli_shim(args: list[str], capsys: pytest.CaptureFixture[str],
                    ports: Iterator[int]) -> tuple[threading.Thread, list[int], int, str]:
    """``youbotloc <args> shim --port P ...`` in a thread, once it says it streams on P.

    The CLI takes ports 1..65535 only, so P is a port that was free a moment ago. If something
    else binds it first, the shim says it cannot bind and exits 2: then the next port of
    ``ports`` is tried. Only a shim that has said it streams on P is returned, so nothing
    talks to whoever else holds a port.
    """
    for port in itertools.islice(ports, 5):
        rc: list[int] = []
        argv = [*args, "shim", "--port", str(port), "--no-ntp", "--duration", "1.5", "--rate",
                "50", "--allow-commands"]
        th = threading.Thread(target=_run_cli, args=(argv, rc))
        th.start()
        started = f"streaming sim base and sim arm on 127.0.0.1:{port} "
        out = err = ""
        while started not in out and th.is_alive():
            got = capsys.readouterr()
            out, err = out + got.out, err + got.err
            time.sleep(0.01)
        if started not in out:
            th.join()  # it exited; take all it said
        got = capsys.readouterr()
        out, err = out + got.out, err + got.err
        if started in out:
            return th, rc, port, out
        assert rc == [2] and f"cannot bind 127.0.0.1:{port}" in err, (rc, out, err)
    pytest.fail("five free ports were taken before the shim could bind one")


def test_cli_shim_streams_sim_base_with_the_configs_key(
        tmp_path: Path, key_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "youbot-pc.yaml"
    cfg.write_text(f"shim:\n  key: {key_path}\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        # the first port tried is held by someone else: the shim moves on to a free one
        taken.bind(("127.0.0.1", 0))
        ports = itertools.chain([taken.getsockname()[1]], iter(_free_port, None))
        th, rc, port, out = _start_cli_shim(["-c", str(cfg)], capsys, ports)
        assert port != taken.getsockname()[1]
    try:
        base, arm = _plugins(port, key_path, read_timeout_s=3.0)
        with base, arm:
            s = base.read()
            assert s.clock == REMOTE
            assert len(arm.read().position_rad) == 5
            base.set_velocity(0.05, 0.0, 0.0)
    finally:
        th.join(10)
    assert rc == [0]
    out += capsys.readouterr().out
    assert "authenticated, commands allowed" in out and "0 packets refused" in out


def test_cli_shim_refuses_a_shim_base(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("base:\n  plugin: shim\n")
    assert main(["-c", str(cfg), "shim", "--duration", "0.1"]) == 2


@pytest.mark.parametrize("args", [["--duration", "nan"], ["--arm-rate", "nan"],
                                  ["--rate", "inf"]])
def test_cli_refuses_non_finite_numbers(args: list[str],
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["shim", "--no-ntp", *args]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_hello_payload_sizes() -> None:
    """A HELLO always carries a cookie field, so the cookie reply is never the larger."""
    hello = encode_packet(b"k", PacketType.HELLO, 1, 1, 0, encode_hello("", None))
    cookie = encode_packet(b"k", PacketType.COOKIE, 1, 1, 0, b"c" * 16)
    assert len(cookie) <= len(hello) == 36 + 16 + 16
