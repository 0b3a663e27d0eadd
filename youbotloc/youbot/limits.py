"""youBot arm joints (reference §4.1): gear ratios, inversion, tick limits, and the joint
limits in driver/URDF radians (the unit conversion is :mod:`youbotloc.youbot.motors`').

Driver limits come from ``youbot-manipulator.cfg`` tick limits; for an inverted joint the tick
range ``[lower, upper]`` becomes ``[-upper, -lower]`` before conversion. URDF limits are from
``limits.urdf.xacro``. The driver range is the narrower one and is the default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from youbotloc.errors import SafetyError
from youbotloc.youbot.motors import TICKS_PER_ROUND, ticks_to_rad

GEAR_RATIOS = (1 / 156, 1 / 156, 1 / 100, 1 / 71, 1 / 71)
INVERTED = (True, True, False, True, True)
TICK_LIMITS = ((-580000, -1000), (-260000, -1000), (-320000, -1000), (-155000, -1000),
               (-255000, -5000))
URDF_LIMITS_RAD = ((0.0, 5.8992), (0.0, 2.7053), (-5.1836, 0.0), (0.0, 3.5779), (0.0, 5.8469))


def _driver_limits() -> tuple[tuple[float, float], ...]:
    out = []
    for (lo, hi), gear, inv in zip(TICK_LIMITS, GEAR_RATIOS, INVERTED):
        a, b = ticks_to_rad(lo, gear, inv), ticks_to_rad(hi, gear, inv)
        out.append((min(a, b), max(a, b)))
    return tuple(out)


DRIVER_LIMITS_RAD: tuple[tuple[float, float], ...] = _driver_limits()


Limits = tuple[tuple[float, float], ...]


def limit_table(name: str) -> Limits:
    """The reference's limits by name: ``"driver"`` (tick limits) or ``"urdf"``."""
    if name == "driver":
        return DRIVER_LIMITS_RAD
    if name == "urdf":
        return URDF_LIMITS_RAD
    raise ValueError(f"unknown limit table {name!r} (driver, urdf)")


def intersect_limits(*tables: Sequence[tuple[float, float]]) -> Limits:
    """The joint-wise intersection of several limit tables (the narrowest range wins).

    Raises:
        SafetyError: a joint's ranges do not overlap at all.
    """
    if not tables:
        raise ValueError("no limit tables")
    n = len(tables[0])
    out = []
    for j in range(n):
        lo = max(float(t[j][0]) for t in tables)
        hi = min(float(t[j][1]) for t in tables)
        if lo >= hi:
            raise SafetyError(f"{joint_name(j)}: the configured joint limits do not overlap "
                              f"(lower {lo:.4f} rad >= upper {hi:.4f} rad)")
        out.append((lo, hi))
    return tuple(out)


def joint_name(index: int) -> str:
    """``arm_joint_<index + 1>``, the URDF name of joint ``index``."""
    return f"arm_joint_{index + 1}"


def check_target(q: Sequence[float], limits: Sequence[tuple[float, float]],
                 margin_rad: float = 0.0) -> None:
    """Refuse a target outside ``limits`` shrunk by ``margin_rad`` on both sides.

    Args:
        q: the target, one angle (rad) per joint.
        limits: ``(lower, upper)`` per joint, radians.
        margin_rad: the safety margin kept from each limit.

    Raises:
        SafetyError: naming the first offending joint, its target and the limit it breaks.
    """
    if len(q) != len(limits):
        raise SafetyError(f"target has {len(q)} joint angles, the arm has {len(limits)}")
    for j, (value, (lo, hi)) in enumerate(zip(q, limits)):
        v = float(value)
        if not math.isfinite(v):
            raise SafetyError(f"{joint_name(j)}: target {v} is not a finite angle")
        if v < lo + margin_rad:
            raise SafetyError(
                f"{joint_name(j)}: target {v:.4f} rad is below the lower limit {lo:.4f} rad "
                f"+ margin {margin_rad:.3f} rad (= {lo + margin_rad:.4f} rad)")
        if v > hi - margin_rad:
            raise SafetyError(
                f"{joint_name(j)}: target {v:.4f} rad is above the upper limit {hi:.4f} rad "
                f"- margin {margin_rad:.3f} rad (= {hi - margin_rad:.4f} rad)")


def tick_limits_to_rad(tick_limits: Sequence[tuple[int, int]], gear_ratios: Sequence[float],
                       inverted: Sequence[bool], offsets_rad: Sequence[float] | None = None,
                       ticks_per_round: int = TICKS_PER_ROUND) -> Limits:
    """Per-joint tick limits to ``(lower, upper)`` radians (an inverted joint swaps ends).

    ``offsets_rad`` is each joint's calibration offset, added to the converted angle.
    """
    offsets = offsets_rad if offsets_rad is not None else (0.0,) * len(tick_limits)
    out = []
    for (lo, hi), gear, inv, off in zip(tick_limits, gear_ratios, inverted, offsets):
        a = ticks_to_rad(lo, gear, inv, ticks_per_round) + off
        b = ticks_to_rad(hi, gear, inv, ticks_per_round) + off
        out.append((min(a, b), max(a, b)))
    return tuple(out)
