"""youBot arm joint limits (reference §4.1), in driver/URDF radians.

Driver limits come from ``youbot-manipulator.cfg`` tick limits; for an inverted joint the tick
range ``[lower, upper]`` becomes ``[-upper, -lower]`` before conversion. URDF limits are from
``limits.urdf.xacro``. The driver range is the narrower one and is the default.
"""

from __future__ import annotations

import math

TICKS_PER_ROUND = 4000
GEAR_RATIOS = (1 / 156, 1 / 156, 1 / 100, 1 / 71, 1 / 71)
INVERTED = (True, True, False, True, True)
TICK_LIMITS = ((-580000, -1000), (-260000, -1000), (-320000, -1000), (-155000, -1000),
               (-255000, -5000))
URDF_LIMITS_RAD = ((0.0, 5.8992), (0.0, 2.7053), (-5.1836, 0.0), (0.0, 3.5779), (0.0, 5.8469))


def ticks_to_rad(ticks: float, gear_ratio: float, inverted: bool,
                 ticks_per_round: int = TICKS_PER_ROUND) -> float:
    """Encoder ticks to joint angle (reference §2.3)."""
    angle = ticks / ticks_per_round * gear_ratio * 2.0 * math.pi
    return -angle if inverted else angle


def rad_to_ticks(angle: float, gear_ratio: float, inverted: bool,
                 ticks_per_round: int = TICKS_PER_ROUND) -> int:
    """Joint angle to the encoder position set-point (reference §2.3)."""
    ticks = round(angle * ticks_per_round / (2.0 * math.pi) / gear_ratio)
    return -ticks if inverted else ticks


def _driver_limits() -> tuple[tuple[float, float], ...]:
    out = []
    for (lo, hi), gear, inv in zip(TICK_LIMITS, GEAR_RATIOS, INVERTED):
        a, b = ticks_to_rad(lo, gear, inv), ticks_to_rad(hi, gear, inv)
        out.append((min(a, b), max(a, b)))
    return tuple(out)


DRIVER_LIMITS_RAD: tuple[tuple[float, float], ...] = _driver_limits()
