"""The axis groups on fakes that speak the protocols: TMCL modules on a pty, the pysoem master.

The groups are driven directly with a minimal params object: whatever has the fields of
``TmclAxesParams`` / ``EthercatAxesParams`` will do.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import pytest

from tests.fakes.soem_master import FakeSoemNetwork
from tests.fakes.tmcl_module import FakeTmclBus, FakeTmclModule, PtyTmclServer
from youbotloc.clock import MonotonicClock, VirtualClock
from youbotloc.drivers.axes import EthercatAxes, TmclAxes
from youbotloc.drivers.ethercat import ControllerMode, EthercatConfig
from youbotloc.drivers.tmcl import Command, MvpType
from youbotloc.drivers.transport import SerialTransportConfig
from youbotloc.errors import DeviceIOError, DeviceStatusError, DeviceTimeoutError
from youbotloc.registry import DeviceContext


@dataclass(frozen=True)
class _TmclParams:
    transport: SerialTransportConfig
    modules: tuple[int, ...] = (1, 1, 1, 2, 2)
    motors: tuple[int, ...] = (2, 1, 0, 1, 0)
    error_flags_param: int | None = 200


@contextmanager
def _tmcl(error_flags_param: int | None = 200) -> Iterator[tuple[TmclAxes, FakeTmclBus]]:
    """Axes 1:2, 1:1, 1:0, 2:1, 2:0 (a 3-axis and a 2-axis module) on a pty; the modules'
    time stands still, so a motor keeps its position whatever its speed."""
    bus = FakeTmclBus([FakeTmclModule(1, 3, time_fn=lambda: 0.0),
                       FakeTmclModule(2, 2, time_fn=lambda: 0.0)])
    with PtyTmclServer(bus) as srv:
        transport = SerialTransportConfig(port=srv.port, baudrate=115200, reply_timeout_s=0.05)
        params = _TmclParams(transport, error_flags_param=error_flags_param)
        yield TmclAxes(params, VirtualClock(9_000)), bus


def test_tmcl_read_gives_each_axis_in_group_order() -> None:
    with _tmcl() as (axes, bus):
        for (m, mot), ticks in zip(axes.axes, (10, 11, 12, 20, 21)):
            bus[m].axes[mot].position = float(ticks)
            bus[m].axes[mot].velocity_rpm = float(-ticks)
        bus[2].axes[0].params[200] = -1  # all 32 bits set: read back unsigned
        axes.open()
        try:
            for m in (1, 2):
                bus[m].requests.clear()
            r = axes.read()
            assert r.ticks == (10, 11, 12, 20, 21) and r.rpm == (-10, -11, -12, -20, -21)
            assert r.flags == (0, 0, 0, 0, 0xFFFFFFFF) and r.t_ns == 9_000
            # positions first (the stamp covers only them), then velocities, then flags
            assert [(q.type, q.motor) for q in bus[1].requests] == [
                (1, 2), (1, 1), (1, 0), (3, 2), (3, 1), (3, 0), (200, 2), (200, 1), (200, 0)]
            bus[1].requests.clear()
            assert axes.read(velocity=False).rpm == (0,) * 5
            assert {q.type for q in bus[1].requests} == {1, 200}
        finally:
            axes.close()


def test_tmcl_commands_go_to_each_axis() -> None:
    with _tmcl(error_flags_param=None) as (axes, bus):
        axes.open()
        try:
            for m in (1, 2):
                bus[m].requests.clear()
            axes.rotate((-5, 7, 0, 1, -1))
            axes.move_to((100, 200, 300, 400, 500))
            axes.stop()
            axes.set(4, (61, 62, 63, 64, 65))
            sent = [(q.command, q.type, q.motor, q.value) for q in bus[2].requests]
            assert sent == [(Command.ROR, 0, 1, 1), (Command.ROL, 0, 0, 1),
                            (Command.MVP, MvpType.ABS, 1, 400), (Command.MVP, MvpType.ABS, 0, 500),
                            (Command.MST, 0, 1, 0), (Command.MST, 0, 0, 0),
                            (Command.SAP, 4, 1, 64), (Command.SAP, 4, 0, 65)]
            assert [bus[1].axes[mot].target for mot in (2, 1, 0)] == [100.0, 200.0, 300.0]
        finally:
            axes.close()


def test_tmcl_global_param_is_asked_once_per_module() -> None:
    with _tmcl() as (axes, bus):
        bus[1].globals[(2, 16)] = 1
        axes.open()
        try:
            assert axes.global_param(16, 2) == (1, 1, 1, 0, 0)
            ggp = [m for m in (1, 2) for q in bus[m].requests if q.command == Command.GGP]
            assert ggp == [1, 2]
        finally:
            axes.close()


def test_tmcl_open_fails_cleanly() -> None:
    with _tmcl() as (axes, bus):
        with pytest.raises(DeviceIOError, match="not open"):
            axes.read()
        assert axes.describe() == {}
        bus[2].faults.silent = 10
        with pytest.raises(DeviceTimeoutError, match="module 2"):
            axes.open()
        assert not axes.transport.is_open
        bus[2].faults.silent = 0

        def refuse(_: TmclAxes) -> None:
            raise DeviceStatusError("primed wrong")

        with pytest.raises(DeviceStatusError, match="primed wrong"):
            axes.open(refuse)
        assert not axes.transport.is_open
        axes.open()
        assert axes.transport.is_open and axes.describe()["transport"] == "SerialTmclTransport"
        axes.close()
        assert axes.describe()["stats"]["requests"] > 0  # kept after close


@dataclass(frozen=True)
class _EcatParams:
    transport: EthercatConfig = field(default_factory=lambda: EthercatConfig("eth7", 500.0))
    slaves: tuple[int, ...] = (3, 1)
    slave_names: tuple[str, ...] = ("TMCM-1632",)


def test_ethercat_axes_write_and_read_in_slave_order() -> None:
    net = FakeSoemNetwork.youbot_base()
    net.motors[2].position, net.motors[0].position = 300.0, 100.0
    net.motors[0].error_flags = 0x8000
    axes = EthercatAxes(_EcatParams(), DeviceContext(clock=MonotonicClock()))
    axes.open(pysoem_module=net.module, check_permissions=False)
    try:
        axes.wait_first_cycle(1.0)
        r = axes.read()
        assert r.ticks == (300, 100) and r.flags == (0, 0x8000) and r.t_ns > 0
        axes.write((1500, -1500), ControllerMode.POSITION_CONTROL)
        assert axes.wait_cycle(1.0) and axes.wait_cycle(1.0)
        assert net.motors[2].outputs_seen[-1] == (1500, ControllerMode.POSITION_CONTROL)
        assert net.motors[0].outputs_seen[-1] == (-1500, ControllerMode.POSITION_CONTROL)
        assert axes.describe()["interface"] == "eth7"
    finally:
        axes.close()
    assert axes.master is None and net.masters[0].close.call_count == 1


def test_ethercat_axes_let_go_of_the_master_when_a_slave_is_wrong() -> None:
    net = FakeSoemNetwork.youbot_base()
    ctx = DeviceContext(clock=MonotonicClock())
    wrong = EthercatAxes(_EcatParams(slave_names=("TMCM-KR-841",)), ctx)
    with pytest.raises(DeviceIOError, match="slave 3 on eth7 is 'TMCM-1632'"):
        wrong.open(pysoem_module=net.module, check_permissions=False)
    assert wrong.master is None and net.masters[0].close.call_count == 1
    with pytest.raises(DeviceIOError, match="not open"):
        wrong.read()
    time.sleep(0)
