"""Driving the base during a recording: the route (``--drive``), the base's limits, and the
thread body that sends the velocity commands."""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from youbotloc.clock import Clock, s_to_ns
from youbotloc.config import Config
from youbotloc.errors import UsageError
from youbotloc.interfaces import BaseDriver

#: (duration_s, vx m/s, vy m/s, wz rad/s): one leg of a driven route.
DriveLeg = tuple[float, float, float, float]

#: seconds between velocity commands (the base's command timeout is longer)
COMMAND_PERIOD_S = 0.1


def shuttle_route(length_m: float, speed_m_s: float, yaw_rate_rad_s: float) -> list[DriveLeg]:
    """Forward ``length_m``, turn 180 degrees on the spot, repeat: the thesis's lab corridor."""
    turn = math.pi / yaw_rate_rad_s
    return [(length_m / speed_m_s, speed_m_s, 0.0, 0.0), (turn, 0.0, 0.0, yaw_rate_rad_s)]


def parse_drive(spec: str | Sequence[DriveLeg] | None, cfg: Config) -> list[DriveLeg] | None:
    """``none``/``None``: no commands; ``route``: :func:`shuttle_route` from ``sim:`` geometry;
    ``vel:VX,VY,WZ``: one constant twist; or a list of legs."""
    if spec is None:
        return None
    if not isinstance(spec, str):
        legs = [tuple(float(v) for v in leg) for leg in spec]
        if not legs or any(len(leg) != 4 or not leg[0] > 0
                           or not all(math.isfinite(v) for v in leg) for leg in legs):
            raise UsageError("a drive route is a list of finite (duration_s > 0, vx, vy, wz)")
        return legs  # type: ignore[return-value]
    if spec == "none":
        return None
    if spec == "route":
        return shuttle_route(cfg.sim.path_length_m, cfg.sim.speed_m_s, cfg.sim.yaw_rate_rad_s)
    if spec.startswith("vel:"):
        try:
            vx, vy, wz = (float(v) for v in spec[4:].split(","))
        except ValueError as err:
            raise UsageError(f"--drive {spec!r}: expected vel:VX,VY,WZ (m/s, m/s, rad/s)") \
                from err
        if not all(math.isfinite(v) for v in (vx, vy, wz)):
            raise UsageError(f"--drive {spec!r}: velocities must be finite numbers")
        return [(3600.0, vx, vy, wz)]
    raise UsageError(f"--drive {spec!r}: expected none, route or vel:VX,VY,WZ")


def drive_limits(base: BaseDriver) -> tuple[float, float] | None:
    """(max linear m/s, max angular rad/s) the base accepts, when it says
    (:meth:`~youbotloc.interfaces.BaseDriver.velocity_limits`: the real drivers and the
    simulated base take theirs from their config's ``max_linear_m_s``/``max_angular_rad_s``)."""
    return base.velocity_limits()


def check_drive(legs: list[DriveLeg] | None, base: BaseDriver | None) -> None:
    """Refuse, before anything is recorded, a drive plan the base would refuse mid-recording.

    Raises:
        UsageError: a drive plan without a base, or a twist over the base's limits.
    """
    if not legs:
        return
    if base is None:
        raise UsageError("--drive needs a base; this recording has none (--no-base, or a "
                         "replay camera)")
    lim = drive_limits(base)
    if lim is None:
        return
    for _dur, vx, vy, wz in legs:
        if math.hypot(vx, vy) > lim[0] or abs(wz) > lim[1]:
            raise UsageError(f"--drive: twist ({vx:g}, {vy:g}, {wz:g}) exceeds the base's "
                             f"limits ({lim[0]:g} m/s, {lim[1]:g} rad/s)")


def follows_own_route(base: BaseDriver) -> bool:
    """True for a simulated base that already drives ``sim.route`` by itself."""
    try:
        route = base.describe().get("route")
    except Exception:
        return False
    return route is not None and route != "none"


def drive_along(base: BaseDriver, legs: list[DriveLeg], clock: Clock, stop: threading.Event,
                event: Callable[..., Any]) -> None:
    """Send each leg's twist every :data:`COMMAND_PERIOD_S` for its duration, the legs over
    and over, until ``stop``; then stop the base. A base that cannot be driven is noted as an
    ``error`` event."""
    period = s_to_ns(COMMAND_PERIOD_S)
    try:
        while not stop.is_set():
            for dur, vx, vy, wz in legs:
                end = clock.now_ns() + s_to_ns(dur)
                while not stop.is_set() and clock.now_ns() < end:
                    base.set_velocity(vx, vy, wz)
                    clock.sleep_ns(period)
                if stop.is_set():
                    break
    except NotImplementedError as err:
        event("error", f"cannot drive: {err}")
    finally:
        with contextlib.suppress(Exception):
            base.stop()
