"""The authenticated shim link across the seeded fault relay (tests/fakes/netfault.py).

The youBot PC side is a real :class:`ShimServer`; the Jetson side the ``shim`` base plugin,
made by the registry with the key file, pointed at the relay instead of the shim. Real
sockets and real time: the faults are datagrams, and the link's timers are its own.

* duplication and reordering: no sample is accepted twice or out of order;
* loss: the samples the link counts as lost are exactly those the relay dropped;
* a 5 s outage: the stream is back within 1 s of the link's return (default link timers);
* the safety case: when the TWISTs stop arriving, the base driver on the youBot PC stops the
  wheels within its command timeout.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from tests.fakes.netfault import FaultRelay, Faults
from tests.fakes.waiting import wait_until
from tests.infer.conftest import LineBase
from youbotloc.clock import REMOTE, MonotonicClock, s_to_ns
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.shim import ShimBase, ShimServer, load_key, write_key
from youbotloc.errors import DeviceTimeoutError
from youbotloc.registry import DeviceContext, create

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def key_path(tmp_path: Path) -> Path:
    return write_key(tmp_path / "shim.key")


@pytest.fixture
def shim(key_path: Path) -> Iterator[ShimServer]:
    # odometry x grows with every read's stamp: the Jetson can put the samples in order
    clock = MonotonicClock(name=REMOTE)
    with ShimServer(LineBase(speed=0.5, clock=clock), None, clock=clock,
                    key=load_key(key_path), port=0, rate_hz=200) as srv:
        yield srv


def _jetson_base(relay: FaultRelay, key_path: Path, **params: object) -> ShimBase:
    host, port = relay.address
    spec = PluginSpec("shim", {"host": host, "port": port, "key": str(key_path), **params})
    return cast(ShimBase, create("base", spec, DeviceContext(clock=MonotonicClock())))


def _received(base: ShimBase) -> int:
    return base.stats.received


def test_duplicated_and_reordered_samples_are_never_accepted_twice_or_late(
        shim: ShimServer, key_path: Path) -> None:
    faults = Faults(delay_s=0.002, jitter_s=0.001, duplicate=0.2, reorder=0.2, reorder_s=0.012,
                    loss=0.05)
    with FaultRelay(shim.address, to_client=faults, seed=21) as relay:
        base = _jetson_base(relay, key_path, mode="queue", read_timeout_s=2.0)
        with base:
            xs = [base.read().odometry.x for _ in range(400)]  # 2 s of the 200 Hz stream
            st = base.stats
            path = relay.snapshot().to_client
    assert all(b > a for a, b in zip(xs, xs[1:])), "a sample accepted twice or out of order"
    assert path.duplicated > 20 and path.reordered > 20 and path.lost > 5
    assert st.rejected.get("replay", 0) > 0  # the second copies, refused
    assert st.rejected.get("late", 0) > 0  # overtaken samples, refused: never delivered late
    # every sequence number the link never accepted was dropped or refused as late
    assert path.lost <= st.lost <= path.lost + st.rejected["late"]
    assert st.sessions == 2 and st.drops == 0  # one subscription throughout (open + cookie)


def test_the_samples_lost_are_the_ones_the_relay_dropped(shim: ShimServer,
                                                         key_path: Path) -> None:
    with FaultRelay(shim.address, seed=22) as relay:
        base = _jetson_base(relay, key_path)
        with base:
            base.read()  # subscribed on a clean link
            relay.set_faults(to_client=Faults(loss=0.1))
            n0 = _received(base)
            assert wait_until(lambda: _received(base) >= n0 + 300, 10.0)
            relay.set_faults(to_client=Faults())
            dropped = relay.snapshot().to_client.dropped
            n1 = _received(base)  # the last gap is closed by a datagram after it
            assert wait_until(lambda: _received(base) >= n1 + 5, 5.0)
            st = base.stats
    assert dropped >= 15
    assert st.lost == dropped
    assert st.drops == 0 and not st.rejected


def test_after_a_five_second_outage_the_stream_is_back_within_a_second(
        shim: ShimServer, key_path: Path) -> None:
    """The link's default timers (HELLO every 0.5 s, link drop after 0.5 s of silence) and the
    shim's (a subscriber forgotten after 3 s): the client subscribes afresh and the shim
    streams again; the gap is in ``stats.gaps``."""
    with FaultRelay(shim.address, seed=23) as relay:
        base = _jetson_base(relay, key_path)
        with base:
            base.read()
            # the cut starts 0.3 s on, away from the HELLO just sent with the subscription:
            # so the link's return does not fall right before a HELLO by construction
            _, end_ns = relay.outage(5.0, after_s=0.3)
            assert wait_until(lambda: base.stats.drops == 1, 3.0)  # the link noticed
            assert wait_until(lambda: len(base.stats.gaps) == 1, 10.0, poll_s=0.001)
            back_ns = time.monotonic_ns()
            s = base.read()
            st = base.stats
            # the shim registers the new subscription as it streams; on a loaded machine its
            # stats may lag the first sample by a moment
            one_subscriber = wait_until(lambda: shim.stats.subscribers == 1, 2.0)
    recovery_s = (back_ns - end_ns) / 1e9
    assert recovery_s <= 1.0, f"stream back {recovery_s:.3f} s after the outage"
    before, after = st.gaps[0]
    assert 5.0 <= (after - before) / 1e9 <= 6.0  # the youBot PC's stamps either side
    assert s.t_ns >= after and st.sessions >= 3  # a new subscription after the drop
    assert one_subscriber


@pytest.fixture
def youbot_pc(tmp_path: Path, key_path: Path, monkeypatch: pytest.MonkeyPatch
              ) -> Iterator[tuple[ShimServer, Any, list[tuple[int, tuple[int, ...]]]]]:
    """A shim on the real driver code: the ``sim`` base (a WheelBase, with its command timeout
    and watchdog) on a real clock, its set-points recorded with the time they went out."""
    cfg = loads_config("sim: {route: none}\n")
    ctx = DeviceContext(cfg, MonotonicClock())
    hw = create("base", PluginSpec("sim", {"command_timeout_s": 0.5}), ctx)
    hw.world.base.command_timeout_ns = s_to_ns(3600.0)  # only the driver's timeout may act
    sent: list[tuple[int, tuple[int, ...]]] = []
    real_send = hw._send_rpm

    def spy(rpm: tuple[int, int, int, int]) -> None:
        sent.append((time.monotonic_ns(), tuple(rpm)))
        real_send(rpm)

    monkeypatch.setattr(hw, "_send_rpm", spy)
    with hw, ShimServer(hw, None, clock=hw.clock, key=load_key(key_path), port=0,
                        rate_hz=100, allow_commands=True) as srv:
        yield srv, hw, sent


def test_the_base_stops_within_its_command_timeout_when_the_link_dies(
        youbot_pc: tuple[ShimServer, Any, list[tuple[int, tuple[int, ...]]]],
        key_path: Path) -> None:
    srv, hw, sent = youbot_pc
    with FaultRelay(srv.address, to_server=Faults(delay_s=0.005, jitter_s=0.002, loss=0.1),
                    to_client=Faults(delay_s=0.005, jitter_s=0.002, loss=0.1),
                    seed=24) as relay:
        base = _jetson_base(relay, key_path)
        stop = threading.Event()

        def drive() -> None:  # the Jetson's driving loop: a TWIST every 50 ms
            while not stop.wait(0.05):
                try:
                    base.set_velocity(0.2, 0.0, 0.0)
                except Exception:
                    pass

        with base:
            assert wait_until(lambda: _received(base) > 0, 5.0)  # subscribed through the loss
            th = threading.Thread(target=drive, daemon=True)
            th.start()
            try:
                assert wait_until(lambda: any(any(r) for _, r in sent), 3.0)
                time.sleep(0.3)  # driving through jitter and 10 % loss: never stopped
                assert hw.stats.command_timeouts == 0
                start_ns, _ = relay.outage(2.0)
                assert wait_until(lambda: hw.stats.command_timeouts == 1, 3.0)
            finally:
                stop.set()
                th.join(2.0)
    moving = [t for t, r in sent if any(r)]
    stops = [t for t, r in sent if not any(r) and t > start_ns]
    assert stops, "the wheels were never stopped"
    last_command = max(t for t in moving if t <= start_ns + 50_000_000)
    stopped_after_s = (stops[0] - last_command) / 1e9
    # the watchdog checks every 50 ms: stopped one check after the timeout (0.51 s measured);
    # the bound leaves a loaded machine 0.15 s more to schedule the watchdog thread
    assert 0.5 <= stopped_after_s <= 0.7, f"stopped {stopped_after_s:.3f} s after the last TWIST"
    assert (stops[0] - start_ns) / 1e9 <= 0.7


def test_a_read_during_the_outage_times_out_cleanly(shim: ShimServer, key_path: Path) -> None:
    with FaultRelay(shim.address, seed=25) as relay:
        base = _jetson_base(relay, key_path, read_timeout_s=0.3, gap_s=0.2)
        with base:
            base.read()
            relay.outage(1.0)
            time.sleep(0.05)
            with pytest.raises(DeviceTimeoutError, match="no base sample from shim .* the "
                                                         "link went silent .* s ago"):
                for _ in range(100):  # what was queued before the cut is read first
                    base.read()
            assert wait_until(lambda: not relay.in_outage(), 2.0)
            assert base.read().odometry.x > 0  # and then it reads again
