"""EtherCAT process-data codec and the pysoem master thread against the fake master."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.fakes.soem_master import FakeMotor, FakeSoemNetwork
from tests.fakes.stepped_clock import SteppedRealtimeClock
from youbotloc.clock import Clock
from youbotloc.drivers import ethercat
from youbotloc.drivers.ethercat import (
    ControllerMode,
    EthercatMaster,
    SlaveInput,
    SlaveOutput,
)
from youbotloc.errors import DeviceIOError, PermissionDeniedError, ProtocolError
from youbotloc.youbot.motors import ErrorFlags

if TYPE_CHECKING:
    from typing import Unpack

i32 = st.integers(-(1 << 31), (1 << 31) - 1)


def test_output_image_layout() -> None:
    assert SlaveOutput(300, ControllerMode.VELOCITY_CONTROL).pack() == \
        bytes.fromhex("2c01000002")
    assert ethercat.decode_output(bytes.fromhex("18fcffff01")) == SlaveOutput(-1000, 1)
    assert ethercat.OUTPUT_LEN == 5 and ethercat.INPUT_LEN == 32


def test_input_image_layout_little_endian() -> None:
    raw = struct.pack("<iiiIiiii", -5, 120, 3000, 0x10001, 7, 8, 9, 10)
    inp = ethercat.decode_input(raw)
    assert inp == SlaveInput(-5, 120, 3000, 0x10001, 7, 8, 9, 10)
    assert raw[:4] == b"\xfb\xff\xff\xff"
    assert inp.faults == ["OVER_CURRENT", "TIMEOUT"]
    assert inp.flags == ErrorFlags.OVER_CURRENT | ErrorFlags.TIMEOUT


@given(st.tuples(i32, i32, i32, st.integers(0, (1 << 32) - 1), i32, i32, i32, i32))
def test_input_round_trip(vals: tuple[int, ...]) -> None:
    inp = SlaveInput(*vals)
    assert ethercat.decode_input(inp.pack()) == inp


@given(i32, st.integers(0, 255))
def test_output_round_trip(v: int, m: int) -> None:
    assert ethercat.decode_output(ethercat.encode_output(v, m)) == SlaveOutput(v, m)


@given(st.binary(max_size=40))
def test_wrong_sizes_are_protocol_errors(data: bytes) -> None:
    if len(data) != 32:
        with pytest.raises(ProtocolError, match="32 bytes"):
            ethercat.decode_input(data)
    if len(data) != 5:
        with pytest.raises(ProtocolError, match="5 bytes"):
            ethercat.decode_output(data)


def test_controller_modes() -> None:
    assert [int(m) for m in ControllerMode] == [0, 1, 2, 3, 4, 6, 7]


def test_cap_net_raw_parsing(tmp_path: Path) -> None:
    p = tmp_path / "status"
    p.write_text("Name:\tx\nCapEff:\t0000000000002000\n")
    assert ethercat.has_cap_net_raw(str(p))
    p.write_text("Name:\tx\nCapEff:\t0000000000000000\n")
    assert not ethercat.has_cap_net_raw(str(p))


class _MasterOptions(TypedDict, total=False):
    clock: Clock
    max_wkc_errors: int


def _master(net: FakeSoemNetwork, **kw: Unpack[_MasterOptions]) -> EthercatMaster:
    return EthercatMaster("eth7", pysoem_module=net.module, check_permissions=False,
                          cycle_hz=500, **kw)


def test_cycle_exchanges_images() -> None:
    net = FakeSoemNetwork.youbot_base()
    with _master(net) as m:
        assert [s.name for s in m.slaves] == ["TMCM-1632"] * 4
        assert m.find_slaves([1, 2, 3, 4], ethercat.BASE_SLAVE_NAMES)[0].position == 1
        m.write_output(2, SlaveOutput(600, ControllerMode.VELOCITY_CONTROL))
        for _ in range(20):
            assert m.wait_cycle(1.0)
        inp = m.read_input(2)
        assert inp.actual_velocity == 600 and inp.actual_position > 0
        assert m.read_input(1).actual_position == 0
        t, imgs = m.read_inputs([1, 2])
        assert t > 0 and imgs[1].target_velocity == 600
        assert m.stats.cycles >= 20 and m.stats.wkc_errors == 0
        master = net.masters[0]
    master.open.assert_called_once_with("eth7")
    assert master.state == net.module.INIT_STATE
    master.close.assert_called()


def test_cycle_is_paced_on_the_monotonic_clock() -> None:
    """A realtime stamp clock stepped back an hour must not stall the cycle for an hour."""
    net = FakeSoemNetwork.youbot_base()
    clock = SteppedRealtimeClock()
    with _master(net, clock=clock) as m:
        assert m.wait_cycle(1.0)
        n = m.stats.cycles
        clock.step(-3600 * 1_000_000_000)
        for _ in range(20):
            assert m.wait_cycle(1.0)
        assert m.stats.cycles >= n + 20
        t, _imgs = m.read_inputs([1])
        assert abs(t - clock.now_ns()) < 1_000_000_000  # stamps follow the stepped clock


def test_missing_slave_and_wrong_name() -> None:
    net = FakeSoemNetwork([FakeMotor(), FakeMotor(name="EK1100")])
    with _master(net) as m:
        with pytest.raises(DeviceIOError, match="slave 3 missing on eth7: found 2"):
            m.find_slaves([1, 2, 3])
        with pytest.raises(DeviceIOError, match="'EK1100', expected one of TMCM-174"):
            m.find_slaves([1, 2], ethercat.BASE_SLAVE_NAMES)


def test_wrong_image_size_is_refused() -> None:
    net = FakeSoemNetwork([FakeMotor(input_len=16)])
    with _master(net) as m, pytest.raises(DeviceIOError, match="16/5-byte"):
        m.find_slaves([1])


def test_no_slaves_found() -> None:
    net = FakeSoemNetwork.youbot_base()
    net.slave_count_override = 0
    with pytest.raises(DeviceIOError, match="no EtherCAT slaves found on eth7"):
        _master(net).open()
    net.masters[0].close.assert_called()


def test_open_failure_and_op_failure() -> None:
    net = FakeSoemNetwork.youbot_base()
    net.open_error = ConnectionError("could not open interface eth7")
    with pytest.raises(DeviceIOError, match="cannot open EtherCAT interface eth7"):
        _master(net).open()
    net.open_error = PermissionError("Operation not permitted")
    with pytest.raises(PermissionDeniedError, match="CAP_NET_RAW"):
        _master(net).open()
    net.open_error = None
    net.reach_op = False
    with pytest.raises(DeviceIOError, match="did not reach OP"):
        _master(net).open()


def test_missing_capability_is_checked_first(monkeypatch: pytest.MonkeyPatch) -> None:
    net = FakeSoemNetwork.youbot_base()
    monkeypatch.setattr(ethercat, "has_cap_net_raw", lambda: False)
    m = EthercatMaster("eth0", pysoem_module=net.module)
    with pytest.raises(PermissionDeniedError, match="lacks CAP_NET_RAW.*setcap cap_net_raw"):
        m.open()
    assert net.masters == []


def test_working_counter_errors_then_link_lost() -> None:
    net = FakeSoemNetwork.youbot_base()
    with _master(net, max_wkc_errors=5) as m:
        assert m.wait_cycle(1.0)
        net.wkc_drop = 3  # a few bad cycles are tolerated
        for _ in range(10):
            m.wait_cycle(1.0)
        assert m.stats.wkc_errors == 3
        m.read_input(1)
        net.wkc_drop_forever = True
        for _ in range(10):
            m.wait_cycle(0.2)
        with pytest.raises(DeviceIOError, match="link on eth7 lost: working counter 0 < 12"):
            m.read_input(1)


def test_shared_master_is_reference_counted() -> None:
    from youbotloc.registry import DeviceContext
    net = FakeSoemNetwork.youbot_base()
    ctx = DeviceContext()
    cfg = ethercat.EthercatConfig(interface="eth5", cycle_hz=200.0)
    a = ethercat.shared_master(ctx, cfg, pysoem_module=net.module, check_permissions=False)
    b = ethercat.shared_master(ctx, cfg, pysoem_module=net.module, check_permissions=False)
    assert a is b
    a.open()
    b.open()
    assert len(net.masters) == 1
    a.close()
    assert a.is_open and a.wait_cycle(1.0)
    b.close()
    assert not a.is_open
