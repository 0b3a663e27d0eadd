"""record/drive.py: the route, the base's limits, and the velocity commands."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from youbotloc.clock import NS_PER_S, VirtualClock
from youbotloc.config import default_config
from youbotloc.errors import UsageError
from youbotloc.interfaces import BaseDriver
from youbotloc.record.drive import (
    check_drive,
    drive_along,
    drive_limits,
    parse_drive,
    shuttle_route,
)
from youbotloc.types import BaseSample


def test_parse_drive() -> None:
    cfg = default_config()
    assert parse_drive("none", cfg) is None
    assert parse_drive(None, cfg) is None
    legs = parse_drive("route", cfg)
    assert legs == shuttle_route(cfg.sim.path_length_m, cfg.sim.speed_m_s,
                                 cfg.sim.yaw_rate_rad_s)
    assert legs is not None and legs[1][0] * legs[1][3] == pytest.approx(np.pi)
    assert parse_drive("vel:0.2,-0.1,0.3", cfg) == [(3600.0, 0.2, -0.1, 0.3)]
    assert parse_drive([(1, 2, 3, 4)], cfg) == [(1.0, 2.0, 3.0, 4.0)]
    for bad in ("fly", "vel:1,2", "vel:nan,0,0", "vel:a,b,c"):
        with pytest.raises(UsageError):
            parse_drive(bad, cfg)
    for legs_bad in ([], [(0.0, 1, 0, 0)], [(1.0, float("inf"), 0, 0)], [(1.0, 0, 0)]):
        with pytest.raises(UsageError, match="drive route"):
            parse_drive(legs_bad, cfg)  # type: ignore[arg-type]  # a 3-tuple leg on purpose


def test_shuttle_route_by_hand() -> None:
    # 4 m at 0.5 m/s: 8 s; a half turn at 0.5 rad/s: pi / 0.5 s
    assert shuttle_route(4.0, 0.5, 0.5) == [(8.0, 0.5, 0.0, 0.0),
                                            (2 * np.pi, 0.0, 0.0, 0.5)]


def test_drive_limits_of_the_simulated_base() -> None:
    from youbotloc.sim import base as sim
    base = sim.SimBase.__new__(sim.SimBase)  # limits only: no world needed
    base.config = sim.SimBaseConfig()
    assert drive_limits(base) == (2.0, 4.0)  # docs/sim.md: the sim accepts 2 m/s, 4 rad/s


class _Base(BaseDriver):
    def __init__(self, clock: VirtualClock, *, drivable: bool = True,
                 max_linear_m_s: float | None = None) -> None:
        self.clock = clock
        self.drivable = drivable
        self.sent: list[tuple[int, tuple[float, float, float]]] = []
        self.stopped = 0
        self.max_linear_m_s = max_linear_m_s

    def velocity_limits(self) -> tuple[float, float] | None:
        return None if self.max_linear_m_s is None else (self.max_linear_m_s, 1.0)

    def read(self) -> BaseSample:
        raise NotImplementedError

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        if not self.drivable:
            raise NotImplementedError("read-only base")
        self.sent.append((self.clock.now_ns(), (vx, vy, wz)))

    def stop(self) -> None:
        self.stopped += 1


def test_check_drive() -> None:
    clock = VirtualClock(0)
    check_drive(None, None)
    with pytest.raises(UsageError, match="needs a base"):
        check_drive([(1.0, 0.1, 0, 0)], None)
    check_drive([(1.0, 0.6, 0.8, 0.0)], _Base(clock, max_linear_m_s=1.0))  # |v| = 1.0: ok
    with pytest.raises(UsageError, match="exceeds"):
        check_drive([(1.0, 0.6, 0.81, 0.0)], _Base(clock, max_linear_m_s=1.0))
    check_drive([(1.0, 9.0, 0, 0)], _Base(clock))  # a base that states no limits


def test_drive_along_sends_each_leg_every_100_ms_and_stops_the_base() -> None:
    clock = VirtualClock(0)
    base = _Base(clock)
    stop = threading.Event()
    legs = [(0.3, 0.1, 0.0, 0.0), (0.2, 0.0, 0.0, 0.5)]

    def run() -> None:
        with clock.participant():
            drive_along(base, legs, clock, stop, lambda *a, **k: None)

    th = threading.Thread(target=run)
    th.start()
    with clock.participant():
        clock.sleep_until_ns(NS_PER_S)  # 1 s: the route twice (0.5 s each)
        stop.set()
    th.join(5.0)
    assert not th.is_alive() and base.stopped == 1
    # commands at 0, .1, .2 (leg 1), .3, .4 (leg 2), .5, .6, .7, .8, .9 (again)
    times = [t for t, _ in base.sent]
    assert times[:10] == [i * NS_PER_S // 10 for i in range(10)]
    twists = [v for _, v in base.sent][:10]
    assert twists == [(0.1, 0.0, 0.0)] * 3 + [(0.0, 0.0, 0.5)] * 2 + \
        [(0.1, 0.0, 0.0)] * 3 + [(0.0, 0.0, 0.5)] * 2


def test_a_base_that_cannot_drive_is_an_event_and_is_stopped() -> None:
    clock = VirtualClock(0)
    base = _Base(clock, drivable=False)
    events: list[tuple[str, str]] = []
    drive_along(base, [(1.0, 0.1, 0, 0)], clock, threading.Event(),
                lambda kind, msg, **kw: events.append((kind, msg)))
    assert events == [("error", "cannot drive: read-only base")] and base.stopped == 1
