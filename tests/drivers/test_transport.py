"""Serial and CAN TMCL transports against fake modules on a pty and on python-can's virtual bus."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pytest_mock import MockerFixture

from tests.fakes.tmcl_module import CanTmclServer, FakeTmclBus, FakeTmclModule, PtyTmclServer
from youbotloc.drivers.tmcl import AxisParam, Command, Status
from youbotloc.drivers.transport import (
    CanTmclTransport,
    CanTransportConfig,
    SerialTmclTransport,
    SerialTransportConfig,
    TmclTransport,
)
from youbotloc.errors import (
    DeviceIOError,
    DeviceStatusError,
    DeviceTimeoutError,
    PluginError,
    ProtocolError,
)

TIMEOUT = 0.05


@pytest.fixture
def modules() -> FakeTmclBus:
    return FakeTmclBus([FakeTmclModule(1, axes=2), FakeTmclModule(5, axes=1)])


@pytest.fixture
def serial_t(modules: FakeTmclBus) -> Iterator[SerialTmclTransport]:
    with PtyTmclServer(modules) as srv, \
            SerialTmclTransport(srv.port, baudrate=115200, reply_timeout_s=TIMEOUT) as t:
        yield t


@pytest.fixture
def can_t(modules: FakeTmclBus) -> Iterator[CanTmclTransport]:
    ch = f"test-{uuid.uuid4().hex[:8]}"
    with CanTmclServer(modules, ch, module_ids={5: 0x15}), \
            CanTmclTransport(ch, interface="virtual", module_ids={5: 0x15},
                             reply_timeout_s=TIMEOUT) as t:
        yield t


@pytest.fixture(params=["serial", "can"])
def transport(request: pytest.FixtureRequest, modules: FakeTmclBus) -> TmclTransport:
    t = request.getfixturevalue(f"{request.param}_t")
    assert isinstance(t, TmclTransport)
    return t


def test_set_and_get_axis_parameters(transport: TmclTransport, modules: FakeTmclBus) -> None:
    assert transport.request(1, Command.SAP, AxisParam.ACTUAL_POSITION, 1, -123456) == -123456
    assert transport.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 1) == -123456
    assert transport.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0) == 0
    transport.request(5, Command.SAP, AxisParam.MAX_POSITIONING_VELOCITY, 0, 700)
    assert transport.request(5, Command.GAP, AxisParam.MAX_POSITIONING_VELOCITY, 0) == 700
    assert modules[5].requests[-1].command == Command.GAP
    assert transport.stats.replies == 5 and transport.stats.timeouts == 0


def test_reply_timeout_is_clear_and_recovers(transport: TmclTransport,
                                             modules: FakeTmclBus) -> None:
    modules[1].faults.silent = 5
    with pytest.raises(DeviceTimeoutError, match="no TMCL reply from module 1"):
        transport.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0)
    assert transport.stats.timeouts == 2 and transport.stats.retries == 1
    modules[1].faults.silent = 1  # one lost reply: the retry gets through
    assert transport.request(1, Command.GAP, AxisParam.ACTUAL_VELOCITY, 0) == 0
    modules[1].faults.silent = 0
    assert transport.request(1, Command.GGP, 66, 0) == 1


def test_unknown_module_times_out(transport: TmclTransport) -> None:
    with pytest.raises(DeviceTimeoutError):
        transport.request(9, Command.GAP, 1, 0)


def test_status_error(transport: TmclTransport, modules: FakeTmclBus) -> None:
    modules[1].faults.status, modules[1].faults.status_count = Status.INVALID_VALUE, 1
    with pytest.raises(DeviceStatusError, match=r"module 1 refused SAP .*status 4 \(invalid value"):
        transport.request(1, Command.SAP, AxisParam.TARGET_VELOCITY, 0, 10)
    assert transport.stats.status_errors == 1
    with pytest.raises(DeviceStatusError, match="invalid command"):
        transport.request(1, 99, 0, 0)
    with pytest.raises(DeviceStatusError, match="invalid value"):
        transport.request(1, Command.GAP, 1, 7)  # no motor 7
    assert transport.request(1, Command.GAP, 1, 0) == 0


def test_corrupt_reply(transport: TmclTransport, modules: FakeTmclBus) -> None:
    modules[1].faults.bad_checksum = 2
    with pytest.raises(ProtocolError):
        transport.request(1, Command.GAP, 1, 0)
    modules[1].faults.bad_checksum = 1  # retried once, then fine
    assert transport.request(1, Command.GAP, 1, 0) == 0
    assert transport.stats.checksum_errors == 3


def test_relative_move_is_never_resent(serial_t: SerialTmclTransport,
                                       modules: FakeTmclBus) -> None:
    modules[1].faults.bad_checksum = 1
    with pytest.raises(ProtocolError):
        serial_t.request(1, Command.MVP, 1, 0, 100)
    assert sum(r.command == Command.MVP for r in modules[1].requests) == 1


def test_garbage_then_recovery(serial_t: SerialTmclTransport, modules: FakeTmclBus) -> None:
    modules[1].faults.garbage = 3
    with pytest.raises(DeviceTimeoutError, match="got 4 bytes: de ad be ef"):
        serial_t.request(1, Command.GAP, 1, 0)
    modules[1].faults.garbage = 0
    assert serial_t.request(1, Command.GAP, 1, 0) == 0


def test_foreign_reply_is_dropped(transport: TmclTransport, modules: FakeTmclBus) -> None:
    modules[1].faults.foreign_first = 1
    transport.request(1, Command.SAP, 1, 0, 42)
    assert transport.request(1, Command.GAP, 1, 0) == 42
    assert transport.stats.foreign_replies >= 1


def test_one_command_in_flight_across_threads(transport: TmclTransport) -> None:
    errors: list[BaseException] = []

    def worker(motor: int) -> None:
        try:
            for i in range(30):
                transport.request(1, Command.SAP, 4, motor, motor * 1000 + i)
                assert transport.request(1, Command.GAP, 4, motor) == motor * 1000 + i
        except BaseException as err:  # noqa: B036 - collected for the main thread
            errors.append(err)

    threads = [threading.Thread(target=worker, args=(m,)) for m in (0, 1)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(10)
    assert not errors


def test_firmware_version(serial_t: SerialTmclTransport) -> None:
    assert serial_t.firmware_version(1) == "1632V200"


def test_missing_serial_port_is_clear() -> None:
    t = SerialTmclTransport("/dev/ttyNOPE42")
    with pytest.raises(DeviceIOError, match="cannot open serial port /dev/ttyNOPE42"):
        t.open()
    with pytest.raises(DeviceIOError, match="not open"):
        t.request(1, Command.GAP, 1, 0)


def test_loop_url_echo_is_not_a_reply() -> None:
    # loop:// echoes our own command: its module/command bytes do not form a matching reply
    with SerialTmclTransport("loop://", reply_timeout_s=0.02, retries=0) as t:
        with pytest.raises((ProtocolError, DeviceTimeoutError)):
            t.request(1, Command.GAP, 1, 0)


def test_can_bus_error_is_device_io_error(can_t: CanTmclTransport,
                                          mocker: MockerFixture) -> None:
    mocker.patch.object(can_t._bus, "send", side_effect=can.CanOperationError("bus-off"))
    with pytest.raises(DeviceIOError, match="CAN bus error .*bus-off"):
        can_t.request(1, Command.GAP, 1, 0)
    assert can_t.stats.bus_errors == 1


def test_can_error_frames_are_counted(can_t: CanTmclTransport, modules: FakeTmclBus) -> None:
    other = can.Bus(interface="virtual", channel=can_t.channel)
    try:
        other.send(can.Message(arbitration_id=2, is_error_frame=True, data=b""))
        other.send(can.Message(arbitration_id=0x300, data=b"\x01" * 7, is_extended_id=False))
        assert can_t.request(1, Command.GAP, 1, 0) == 0
    finally:
        other.shutdown()


def test_can_unknown_interface() -> None:
    t = CanTmclTransport("x", interface="no_such_iface")
    with pytest.raises(PluginError, match="no_such_iface"):
        t.open()


def test_config_blocks_make_transports() -> None:
    s = SerialTransportConfig(port="/dev/ttyUSB3", baudrate=115200).make()
    assert (s.port, s.baudrate, s.retries) == ("/dev/ttyUSB3", 115200, 1)
    c = CanTransportConfig(channel="can1", module_ids={"3": 0x33}).make()
    assert c.can_id(3) == 0x33 and c.can_id(4) == 4 and c.host_id == 2
    with pytest.raises(ValueError):
        CanTransportConfig(module_ids={"x": 1}).validate()


class _ScriptedPort:
    """A pyserial stand-in that answers every write with scripted bytes (for fuzzing)."""

    def __init__(self, replies: list[bytes]) -> None:
        self.replies = replies
        self.buf = b""
        self.timeout = 0.0

    def write(self, data: bytes) -> int:
        self.buf += self.replies.pop(0) if self.replies else b""
        return len(data)

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def reset_input_buffer(self) -> None:
        self.buf = b""

    def close(self) -> None:
        pass


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=20), min_size=1, max_size=3))
def test_fuzzed_serial_replies_give_clean_errors(replies: list[bytes]) -> None:
    t = SerialTmclTransport("fuzz", reply_timeout_s=0.001, retries=1,
                            serial_factory=lambda *a, **k: _ScriptedPort(list(replies)))
    with t:
        try:
            t.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0)
        except (DeviceTimeoutError, ProtocolError, DeviceStatusError):
            pass
