"""The youBot's motor controllers: encoder and speed units, int32 counters, error flags.

One table for every joint and wheel (reference §2.2-2.3, ``YouBotJoint.cpp``):

* ``angle = ticks / ticks_per_round * gear_ratio * 2 pi`` (negated when inverted), and the
  position set-point its rounded inverse;
* ``w = rpm / 60 * gear_ratio * 2 pi`` (negated when inverted), and the rpm set-point its
  rounded inverse;
* the encoder counters are int32 and wrap (:func:`wrap_int32`, :func:`unwrap_int32`);
* the ``errorFlags`` word of every controller (``MailboxErrorFlags``): :class:`ErrorFlags`,
  the fault subset :data:`FAULT_FLAGS` and :func:`flag_names`, which names unknown bits
  ``BIT_0x...`` one bit at a time.

The gear ratios themselves are per device: the wheels' in :mod:`~youbotloc.youbot.mecanum`,
the joints' in :mod:`~youbotloc.youbot.limits`.
"""

from __future__ import annotations

import enum
import math

#: ``EncoderTicksPerRound`` of every youBot motor (base and arm cfg files)
TICKS_PER_ROUND = 4000

_TWO_PI = 2.0 * math.pi


def ticks_to_rad(ticks: float, gear_ratio: float, inverted: bool = False,
                 ticks_per_round: int = TICKS_PER_ROUND) -> float:
    """Encoder ticks to the angle at the gear's output, radians (reference §2.3)."""
    angle = ticks / ticks_per_round * gear_ratio * _TWO_PI
    return -angle if inverted else angle


def rad_to_ticks_float(angle: float, gear_ratio: float, inverted: bool = False,
                       ticks_per_round: int = TICKS_PER_ROUND) -> float:
    """The exact (unrounded) inverse of :func:`ticks_to_rad`."""
    ticks = angle * ticks_per_round / _TWO_PI / gear_ratio
    return -ticks if inverted else ticks


def rad_to_ticks(angle: float, gear_ratio: float, inverted: bool = False,
                 ticks_per_round: int = TICKS_PER_ROUND) -> int:
    """An angle to the encoder position set-point: ``round(angle * ticks / 2 pi / gear)``,
    negated when inverted (reference §2.3; ``round`` is symmetric, so the order of rounding
    and negation does not matter)."""
    return round(rad_to_ticks_float(angle, gear_ratio, inverted, ticks_per_round))


def rpm_to_rad_s(motor_rpm: float, gear_ratio: float, inverted: bool = False) -> float:
    """Motor-axis rpm to the angular velocity at the gear's output, rad/s (reference §2.3)."""
    w = motor_rpm / 60.0 * gear_ratio * _TWO_PI
    return -w if inverted else w


def rad_s_to_rpm(w: float, gear_ratio: float, inverted: bool = False) -> float:
    """The exact inverse of :func:`rpm_to_rad_s`; the set-point is its ``round``."""
    rpm = w / (gear_ratio * _TWO_PI) * 60.0
    return -rpm if inverted else rpm


# -- int32 counters ---------------------------------------------------------------------------

def wrap_int32(value: int) -> int:
    """``value`` as the int32 counter shows it (two's complement wrap)."""
    return ((int(value) + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def unwrap_int32(previous: int, current: int) -> int:
    """The signed step from ``previous`` to ``current`` for int32 counters that wrap."""
    step = (current - previous) & 0xFFFFFFFF
    return step - (1 << 32) if step >= (1 << 31) else step


# -- errorFlags -------------------------------------------------------------------------------

class ErrorFlags(enum.IntFlag):
    """``errorFlags`` bits of a controller (``MailboxErrorFlags``, reference §2.2)."""

    OVER_CURRENT = 0x1
    UNDER_VOLTAGE = 0x2
    OVER_VOLTAGE = 0x4
    OVER_TEMPERATURE = 0x8
    MOTOR_HALTED = 0x10
    HALL_SENSOR_ERROR = 0x20
    VELOCITY_MODE = 0x200
    POSITION_MODE = 0x400
    TORQUE_MODE = 0x800
    POSITION_REACHED = 0x4000
    INITIALIZED = 0x8000
    TIMEOUT = 0x10000
    I2T_EXCEEDED = 0x20000


#: the bits that mean the motor cannot move safely (the others are state bits)
FAULT_FLAGS = (ErrorFlags.OVER_CURRENT | ErrorFlags.UNDER_VOLTAGE | ErrorFlags.OVER_VOLTAGE
               | ErrorFlags.OVER_TEMPERATURE | ErrorFlags.HALL_SENSOR_ERROR
               | ErrorFlags.TIMEOUT | ErrorFlags.I2T_EXCEEDED)
FAULT_MASK = int(FAULT_FLAGS)
#: every bit the reference names
KNOWN_MASK = sum(int(f) for f in ErrorFlags)
#: the named state bits (information, not faults)
STATUS_MASK = KNOWN_MASK & ~FAULT_MASK


def unknown_bit_name(bit: int) -> str:
    """The one name of a bit the reference does not name: ``BIT_0x40``."""
    return f"BIT_0x{bit:x}"


def flag_names(flags: int) -> list[str]:
    """Names of the set bits of a 32-bit ``errorFlags`` word: the named bits in bit order,
    then each bit the reference does not name as :func:`unknown_bit_name` (``BIT_0x...``)."""
    word = int(flags) & 0xFFFFFFFF
    out = [f.name for f in ErrorFlags if word & f and f.name]
    unknown = word & ~KNOWN_MASK
    out += [unknown_bit_name(1 << i) for i in range(32) if unknown >> i & 1]
    return out


def fault_names(flags: int) -> list[str]:
    """Names of the set fault bits only (:data:`FAULT_FLAGS`)."""
    return flag_names(int(flags) & FAULT_MASK)
