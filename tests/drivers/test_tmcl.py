"""TMCL codec: golden byte traces from the reference (§3.8), round trips, fuzzed replies."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.drivers import tmcl
from youbotloc.drivers.tmcl import AxisParam, Command, Status, TmclReply, TmclRequest
from youbotloc.errors import DeviceStatusError, ProtocolError

u8 = st.integers(0, 255)
i32 = st.integers(-(1 << 31), (1 << 31) - 1)

# reference §3.8, module address 1
GOLDEN = [
    ((1, Command.ROR, 0, 0, 1000), "01 01 00 00 00 00 03 e8 ed", "01 00 00 00 00 03 e8"),
    ((1, Command.GAP, AxisParam.ACTUAL_POSITION, 0, 0), "01 06 01 00 00 00 00 00 08",
     "06 01 00 00 00 00 00"),
    ((1, Command.MVP, tmcl.MvpType.ABS, 0, -5000), "01 04 00 00 ff ff ec 78 67",
     "04 00 00 ff ff ec 78"),
    ((1, Command.SAP, AxisParam.TARGET_VELOCITY, 0, 500), "01 05 02 00 00 00 01 f4 fd",
     "05 02 00 00 00 01 f4"),
]


@pytest.mark.parametrize("args,serial,can", GOLDEN)
def test_golden_frames(args: tuple[int, ...], serial: str, can: str) -> None:
    assert tmcl.encode_command(*args).hex(" ") == serial
    assert tmcl.encode_can_request(*args[1:]).hex(" ") == can
    req = tmcl.decode_command(bytes.fromhex(serial))
    assert (req.address, req.command, req.type, req.motor, req.value) == args
    assert tmcl.decode_can_request(bytes.fromhex(can), 1) == req


def test_numbers_match_reference() -> None:
    assert (Command.SAP, Command.GAP, Command.MST, Command.GET_FIRMWARE_VERSION) == (5, 6, 3, 136)
    assert [int(p) for p in list(AxisParam)[:5]] == [0, 1, 2, 3, 4]
    assert AxisParam.CLEAR_MOTOR_CONTROLLER_TIMEOUT_FLAG == 158
    assert tmcl.GlobalParam.SERIAL_ADDRESS == 66 and tmcl.GlobalParam.CAN_RECEIVE_ID == 71


def test_reply_decoding_and_signed_value() -> None:
    frame = tmcl.encode_reply(2, 1, 100, Command.GAP, -5000)
    assert frame[:8].hex(" ") == "02 01 64 06 ff ff ec 78"
    assert frame[8] == sum(frame[:8]) & 0xFF
    assert tmcl.decode_reply(frame) == TmclReply(2, 1, 100, 6, -5000)


@given(u8, u8, u8, u8, i32)
def test_command_round_trip(a: int, c: int, t: int, m: int, v: int) -> None:
    frame = tmcl.encode_command(a, c, t, m, v)
    assert len(frame) == 9 and frame[8] == tmcl.checksum(frame[:8])
    assert tmcl.decode_command(frame) == TmclRequest(a, c, t, m, v)
    assert tmcl.decode_can_request(tmcl.encode_can_request(c, t, m, v), a) == TmclRequest(a, c, t,
                                                                                          m, v)


@given(u8, u8, u8, u8, i32)
def test_reply_round_trip(r: int, a: int, s: int, c: int, v: int) -> None:
    assert tmcl.decode_reply(tmcl.encode_reply(r, a, s, c, v)) == TmclReply(r, a, s, c, v)
    assert tmcl.decode_can_reply(tmcl.encode_can_reply(a, s, c, v), r) == TmclReply(r, a, s, c, v)


def test_unsigned_values_accepted_and_reinterpreted() -> None:
    frame = tmcl.encode_command(1, 5, 1, 0, 0xFFFFFFFF)
    assert tmcl.decode_command(frame).value == -1
    with pytest.raises(ValueError):
        tmcl.encode_command(1, 5, 1, 0, 1 << 32)
    with pytest.raises(ValueError):
        tmcl.encode_command(256, 5, 1, 0, 0)


@given(st.binary(max_size=20))
def test_fuzzed_replies_give_protocol_error_or_a_reply(data: bytes) -> None:
    for decode in (tmcl.decode_reply, tmcl.decode_command):
        try:
            out = decode(data)
        except ProtocolError as err:
            assert "TMCL" in str(err)
        else:
            assert len(data) == 9 and data[8] == sum(data[:8]) & 0xFF
            assert out is not None
    try:
        tmcl.decode_can_reply(data)
    except ProtocolError:
        assert len(data) not in (7, 8)


@given(st.binary(min_size=9, max_size=9), st.integers(0, 8), st.integers(1, 255))
def test_any_single_byte_corruption_is_detected(frame: bytes, pos: int, delta: int) -> None:
    good = frame[:8] + bytes([tmcl.checksum(frame[:8])])
    bad = bytearray(good)
    bad[pos] = (bad[pos] + delta) & 0xFF
    with pytest.raises(ProtocolError, match="checksum"):
        tmcl.decode_reply(bytes(bad))


def test_not_bytes_is_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        tmcl.decode_reply("012345678")  # type: ignore[arg-type]  # a str on purpose


def test_status_mapping() -> None:
    req = TmclRequest(1, Command.SAP, 200, 0, 5)
    assert tmcl.check_reply(req, TmclReply(2, 1, Status.SUCCESS, Command.SAP, 5)) == 5
    assert tmcl.check_reply(req, TmclReply(2, 1, Status.LOADED_INTO_EEPROM, Command.SAP, 5)) == 5
    with pytest.raises(DeviceStatusError, match=r"status 3 \(wrong type"):
        tmcl.check_reply(req, TmclReply(2, 1, Status.WRONG_TYPE, Command.SAP, 0))
    with pytest.raises(DeviceStatusError, match="unknown status 77"):
        tmcl.check_reply(req, TmclReply(2, 1, 77, Command.SAP, 0))
    with pytest.raises(ProtocolError, match="module 4"):
        tmcl.check_reply(req, TmclReply(2, 4, 100, Command.SAP, 0))
    with pytest.raises(ProtocolError, match="command 6"):
        tmcl.check_reply(req, TmclReply(2, 1, 100, Command.GAP, 0))
    assert "wrong checksum" in tmcl.status_text(1)
