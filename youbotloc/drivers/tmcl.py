"""Trinamic TMCL frames: pure encode/decode, no I/O (reference §3).

Serial (RS-485/RS-232/USB) frames are 9 bytes, value MSB first, checksum = 8-bit sum of
bytes 0..7::

    command  [module address][command][type][motor/bank][v3][v2][v1][v0][checksum]
    reply    [reply address][module address][status][command][v3][v2][v1][v0][checksum]

Over CAN the address byte and the checksum are dropped and the payload is 7 bytes; the CAN id
is the module's receive id (request) or the host/reply id (reply)::

    request  [command][type][motor][v3][v2][v1][v0]
    reply    [module address][status][command][v3][v2][v1][v0]

Every decoder raises :class:`~youbotloc.errors.ProtocolError` (never ``struct.error`` or
``IndexError``) on malformed input, and :func:`check_status` turns an error status into a
:class:`~youbotloc.errors.DeviceStatusError` naming the status.

>>> encode_command(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0, 0).hex(" ")
'01 06 01 00 00 00 00 00 08'
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from youbotloc.errors import DeviceStatusError, ProtocolError

FRAME_LEN = 9
CAN_LEN = 7

_FRAME = struct.Struct(">BBBBIB")
_CAN_REQ = struct.Struct(">BBBI")
_CAN_REP = struct.Struct(">BBBI")

INT32_MIN = -(1 << 31)
UINT32_MAX = (1 << 32) - 1


class Command(enum.IntEnum):
    """TMCL command numbers (``pytrinamic`` ``TMCLCommand`` = youbot_driver)."""

    ROR = 1
    ROL = 2
    MST = 3
    MVP = 4
    SAP = 5
    GAP = 6
    STAP = 7
    RSAP = 8
    SGP = 9
    GGP = 10
    STGP = 11
    RSGP = 12
    RFS = 13
    SIO = 14
    GIO = 15
    SCO = 30
    GCO = 31
    CCO = 32
    APPLICATION_STOP = 128
    APPLICATION_RUN = 129
    APPLICATION_RESET = 131
    GET_FIRMWARE_VERSION = 136
    TARGET_POSITION_REACHED = 138


class MvpType(enum.IntEnum):
    """``MVP`` type numbers."""

    ABS = 0
    REL = 1
    COORD = 2


class AxisParam(enum.IntEnum):
    """Axis parameter numbers (type byte of SAP/GAP) the drivers use (reference §2.4, §3.5).

    Units on the youBot modules: positions in encoder ticks, velocities in motor rpm.
    """

    TARGET_POSITION = 0
    ACTUAL_POSITION = 1
    TARGET_VELOCITY = 2
    ACTUAL_VELOCITY = 3
    MAX_POSITIONING_VELOCITY = 4
    MAX_VELOCITY_TO_SET_POSITION = 7
    SPEED_CONTROL_SWITCHING_THRESHOLD = 8
    POSITION_TARGET_REACHED_DISTANCE = 10
    MOTOR_ACCELERATION = 11
    POSITION_CONTROL_SWITCHING_THRESHOLD = 12
    VELOCITY_THRESHOLD_FOR_HALL_FX = 14
    INITIALIZE_JOINT = 15
    CLEAR_I2T_EXCEEDED_FLAG = 29
    RAMP_GENERATOR_SPEED_AND_POSITION = 146
    CLEAR_MOTOR_CONTROLLER_TIMEOUT_FLAG = 158


class GlobalParam(enum.IntEnum):
    """Global parameters, bank 0 (reference §3.6); bank 2 index 16 is youBot's calibrated flag."""

    SERIAL_BAUD_RATE = 65
    SERIAL_ADDRESS = 66
    CAN_BIT_RATE = 69
    CAN_REPLY_ID = 70
    CAN_RECEIVE_ID = 71
    SERIAL_HOST_ADDRESS = 76


USER_VARIABLE_BANK = 2
CALIBRATED_FLAG_INDEX = 16


class Status(enum.IntEnum):
    """Reply status codes (reference §3.3 and the EtherCAT mailbox enum §2.4)."""

    WRONG_CHECKSUM = 1
    INVALID_COMMAND = 2
    WRONG_TYPE = 3
    INVALID_VALUE = 4
    CONFIGURATION_EEPROM_LOCKED = 5
    COMMAND_NOT_AVAILABLE = 6
    REPLY_WRITE_PROTECTED = 8
    SUCCESS = 100
    LOADED_INTO_EEPROM = 101


STATUS_TEXT = {
    Status.WRONG_CHECKSUM: "wrong checksum (the module rejected our frame)",
    Status.INVALID_COMMAND: "invalid command",
    Status.WRONG_TYPE: "wrong type (unknown parameter number)",
    Status.INVALID_VALUE: "invalid value",
    Status.CONFIGURATION_EEPROM_LOCKED: "configuration EEPROM locked",
    Status.COMMAND_NOT_AVAILABLE: "command not available",
    Status.REPLY_WRITE_PROTECTED: "write protected",
    Status.SUCCESS: "success",
    Status.LOADED_INTO_EEPROM: "command loaded into EEPROM",
}

OK_STATUSES = frozenset({Status.SUCCESS, Status.LOADED_INTO_EEPROM})


def status_text(status: int) -> str:
    """Human-readable meaning of a status byte (``"unknown status 7"`` for others)."""
    try:
        return STATUS_TEXT[Status(status)]
    except ValueError:
        return f"unknown status {status}"


def _name(enum_cls: type[enum.IntEnum], value: int) -> str:
    try:
        return enum_cls(value).name
    except ValueError:
        return str(value)


@dataclass(frozen=True, slots=True)
class TmclRequest:
    """One TMCL command. ``value`` is a signed int32 (unsigned up to 2**32-1 accepted)."""

    address: int
    command: int
    type: int
    motor: int
    value: int = 0

    def __str__(self) -> str:
        return (f"{_name(Command, self.command)} type {self.type} motor {self.motor} "
                f"value {self.value} to module {self.address}")


@dataclass(frozen=True, slots=True)
class TmclReply:
    """One TMCL reply; ``value`` is decoded as a signed int32."""

    reply_address: int
    module_address: int
    status: int
    command: int
    value: int

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES


def checksum(data: bytes | bytearray) -> int:
    """8-bit sum of ``data`` (bytes 0..7 of a serial frame)."""
    return sum(data) & 0xFF


def _u8(name: str, v: int) -> int:
    if not isinstance(v, int) or not 0 <= v <= 0xFF:
        raise ValueError(f"TMCL {name} must be 0..255, got {v!r}")
    return v


def _u32(v: int) -> int:
    if not isinstance(v, int) or not INT32_MIN <= v <= UINT32_MAX:
        raise ValueError(f"TMCL value must fit 32 bits, got {v!r}")
    return v & 0xFFFFFFFF


def to_int32(u: int) -> int:
    """Reinterpret an unsigned 32-bit integer as signed."""
    u &= 0xFFFFFFFF
    return u - (1 << 32) if u & 0x80000000 else u


def encode_command(address: int, command: int, type: int, motor: int, value: int = 0) -> bytes:
    """The 9-byte serial command frame with checksum.

    Raises:
        ValueError: a field is out of range (a programming error, not a device fault).
    """
    body = _FRAME.pack(_u8("address", address), _u8("command", command), _u8("type", type),
                       _u8("motor", motor), _u32(value), 0)[:8]
    return body + bytes([checksum(body)])


def encode_request(req: TmclRequest) -> bytes:
    """:func:`encode_command` for a :class:`TmclRequest`."""
    return encode_command(req.address, req.command, req.type, req.motor, req.value)


def _check_frame(frame: bytes | bytearray, what: str) -> tuple[int, int, int, int, int]:
    if not isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"TMCL {what}: expected bytes, got {type(frame).__name__}")
    frame = bytes(frame)
    if len(frame) != FRAME_LEN:
        raise ProtocolError(f"TMCL {what}: expected {FRAME_LEN} bytes, got {len(frame)}"
                            f" ({frame.hex(' ')})")
    a, b, c, d, v, cs = _FRAME.unpack(frame)
    if checksum(frame[:8]) != cs:
        raise ProtocolError(f"TMCL {what}: wrong checksum 0x{cs:02x}, expected "
                            f"0x{checksum(frame[:8]):02x} ({frame.hex(' ')})")
    return a, b, c, d, v


def decode_command(frame: bytes | bytearray) -> TmclRequest:
    """Parse a 9-byte serial command frame (what a module receives)."""
    a, c, t, m, v = _check_frame(frame, "command")
    return TmclRequest(a, c, t, m, to_int32(v))


def encode_reply(reply_address: int, module_address: int, status: int, command: int,
                 value: int) -> bytes:
    """The 9-byte serial reply frame (what a module sends back)."""
    body = _FRAME.pack(_u8("reply address", reply_address), _u8("module address", module_address),
                       _u8("status", status), _u8("command", command), _u32(value), 0)[:8]
    return body + bytes([checksum(body)])


def decode_reply(frame: bytes | bytearray) -> TmclReply:
    """Parse a 9-byte serial reply; :class:`ProtocolError` on wrong length or checksum."""
    r, a, s, c, v = _check_frame(frame, "reply")
    return TmclReply(r, a, s, c, to_int32(v))


def encode_can_request(command: int, type: int, motor: int, value: int = 0) -> bytes:
    """The 7-byte CAN payload of a command (address and checksum dropped)."""
    return _CAN_REQ.pack(_u8("command", command), _u8("type", type), _u8("motor", motor),
                         _u32(value))


def decode_can_request(data: bytes | bytearray, address: int = 0) -> TmclRequest:
    """Parse a 7-byte CAN command payload; ``address`` is the module it was sent to."""
    data = _check_can(data, "request")
    c, t, m, v = _CAN_REQ.unpack(data)
    return TmclRequest(address, c, t, m, to_int32(v))


def encode_can_reply(module_address: int, status: int, command: int, value: int) -> bytes:
    """The 7-byte CAN payload of a reply."""
    return _CAN_REP.pack(_u8("module address", module_address), _u8("status", status),
                         _u8("command", command), _u32(value))


def decode_can_reply(data: bytes | bytearray, reply_id: int = 0) -> TmclReply:
    """Parse a 7-byte CAN reply payload; ``reply_id`` is the CAN id it came on."""
    data = _check_can(data, "reply")
    a, s, c, v = _CAN_REP.unpack(data)
    return TmclReply(reply_id & 0xFF, a, s, c, to_int32(v))


def _check_can(data: bytes | bytearray, what: str) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"TMCL CAN {what}: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    # Some modules pad to 8 bytes; the 8th byte is ignored.
    if len(data) not in (CAN_LEN, CAN_LEN + 1):
        raise ProtocolError(f"TMCL CAN {what}: expected {CAN_LEN} bytes, got {len(data)}"
                            f" ({data.hex(' ')})")
    return data[:CAN_LEN]


def check_reply(req: TmclRequest, reply: TmclReply) -> int:
    """Check that ``reply`` answers ``req`` and has a success status; return its value.

    Raises:
        ProtocolError: the reply is for another module or command.
        DeviceStatusError: the module answered with an error status.
    """
    if reply.command != req.command:
        raise ProtocolError(f"TMCL reply for command {reply.command} while waiting for "
                            f"{_name(Command, req.command)} from module {req.address}")
    if reply.module_address != req.address:
        raise ProtocolError(f"TMCL reply from module {reply.module_address} while waiting "
                            f"for module {req.address}")
    return check_status(req, reply)


def check_status(req: TmclRequest, reply: TmclReply) -> int:
    """Return the reply's value, or raise :class:`DeviceStatusError` for an error status."""
    if reply.status not in OK_STATUSES:
        raise DeviceStatusError(f"TMCL module {req.address} refused "
                                f"{_name(Command, req.command)} type {req.type} motor "
                                f"{req.motor}: status {reply.status} ({status_text(reply.status)})")
    return reply.value
