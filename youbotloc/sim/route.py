"""Routes the simulated base drives: analytic poses as a function of time.

A route is a chain of segments between planar poses. Each segment moves holonomically (the
mecanum base translates and turns at once) with a smooth speed profile: cosine ramps up and
down and a cruise in between, limited by the linear speed and the yaw rate. A translation
segment can carry a heading wobble (``A sin(k pi s)``) so the camera sees the corridor at varied
angles. Yaw is kept unwrapped inside the route; callers wrap it for output.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from youbotloc.config.sim import SimConfig
from youbotloc.geometry import wrap_angle
from youbotloc.types import Pose2D

RAMP_S = 1.0


def _progress(t: float, duration: float, ramp: float) -> tuple[float, float]:
    """Fraction done and its rate at ``t`` into a segment (cosine ramps, flat cruise)."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0
    h = 1.0 / (duration - ramp)  # cruise rate so that the whole integrates to 1

    def up(tt: float) -> tuple[float, float]:
        x = math.pi * tt / ramp
        if x < 1e-3:  # series: avoids cancellation (and a negative result) near the start
            p = h * ramp / (2.0 * math.pi) * (x ** 3 / 6.0 - x ** 5 / 120.0)
        else:
            p = h * (tt / 2.0 - ramp / (2.0 * math.pi) * math.sin(x))
        return max(0.0, p), h * (1.0 - math.cos(x)) / 2.0

    if t < ramp:
        return up(t)
    if t > duration - ramp:
        p, r = up(duration - t)
        return 1.0 - p, r
    return h * (ramp / 2.0 + (t - ramp)), h


@dataclass(frozen=True)
class Segment:
    """Motion from ``start`` by ``(dx, dy, dyaw)`` over ``duration`` seconds."""

    t0: float
    start: tuple[float, float, float]
    delta: tuple[float, float, float]
    duration: float
    ramp: float
    wobble: float = 0.0
    wobble_k: int = 1

    def state(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """World pose ``(x, y, yaw)`` and world velocity ``(vx, vy, wz)`` at route time ``t``."""
        s, ds = _progress(t - self.t0, self.duration, self.ramp)
        x0, y0, a0 = self.start
        dx, dy, da = self.delta
        yaw = a0 + da * s
        wz = da * ds
        if self.wobble:
            k = self.wobble_k * math.pi
            yaw += self.wobble * math.sin(k * s)
            wz += self.wobble * k * math.cos(k * s) * ds
        return (x0 + dx * s, y0 + dy * s, yaw), (dx * ds, dy * ds, wz)


class Route:
    """A chain of segments that repeats after its last one.

    Args:
        segments: consecutive segments (each starts where the previous ends).
    """

    def __init__(self, segments: list[Segment]) -> None:
        if not segments:
            raise ValueError("a route needs at least one segment")
        self.segments = segments
        self._t0 = [s.t0 for s in segments]
        last = segments[-1]
        self.duration = last.t0 + last.duration
        end = last.state(self.duration)[0]
        first = segments[0].start
        # yaw offset per lap (a loop route turns a full circle each lap)
        self._lap_yaw = end[2] - first[2]

    @property
    def start(self) -> Pose2D:
        x, y, a = self.segments[0].start
        return Pose2D(x, y, wrap_angle(a))

    def state(self, t_s: float) -> tuple[Pose2D, tuple[float, float, float]]:
        """Pose (yaw wrapped) and body-frame twist ``(vx, vy, wz)`` at ``t_s`` since the start."""
        lap, t = divmod(max(0.0, t_s), self.duration)
        i = max(0, bisect.bisect_right(self._t0, t) - 1)
        (x, y, yaw), (vx, vy, wz) = self.segments[i].state(t)
        yaw += lap * self._lap_yaw
        c, s = math.cos(yaw), math.sin(yaw)
        return Pose2D(x, y, wrap_angle(yaw)), (c * vx + s * vy, -s * vx + c * vy, wz)

    def pose(self, t_s: float) -> Pose2D:
        """The pose at ``t_s`` seconds since the start."""
        return self.state(t_s)[0]

    def length_m(self) -> float:
        """Distance driven in one lap (without the wobble)."""
        return sum(math.hypot(s.delta[0], s.delta[1]) for s in self.segments)


class _Builder:
    def __init__(self, start: tuple[float, float, float], speed: float, yaw_rate: float) -> None:
        self.pose = start
        self.speed = speed
        self.yaw_rate = yaw_rate
        self.t = 0.0
        self.segments: list[Segment] = []

    def to(self, x: float, y: float, yaw: float, wobble: float = 0.0, k: int = 1) -> None:
        x0, y0, a0 = self.pose
        dx, dy, da = x - x0, y - y0, yaw - a0
        dist = math.hypot(dx, dy)
        if dist < 1e-9 and abs(da) < 1e-9:
            return
        # time for the linear part and for the turn (including the wobble's extra turning)
        t_lin = dist / self.speed + RAMP_S
        t_rot = (abs(da) + 2.0 * abs(wobble) * k) / self.yaw_rate + RAMP_S
        duration = max(t_lin, t_rot, 2.0 * RAMP_S)
        ramp = min(RAMP_S, duration / 2.0)
        self.segments.append(Segment(self.t, self.pose, (dx, dy, da), duration, ramp, wobble, k))
        self.t += duration
        self.pose = (x, y, yaw)

    def pause(self, seconds: float) -> None:
        if seconds <= 0:
            return
        self.segments.append(Segment(self.t, self.pose, (0.0, 0.0, 0.0), seconds, seconds / 2))
        self.t += seconds


def shuttle(sim: SimConfig, rng: np.random.Generator, laps: int = 30) -> Route:
    """Back and forth along the corridor on three lanes across ``path_width_m``.

    Each pass drives the path's length facing the direction of travel with a random heading
    wobble, then turns round on the spot (alternating turn directions) and slides sideways to
    the next lane: lanes 0, 1, 2, 1, 0... so both directions of every lane are seen.
    """
    lanes = [0.0] if sim.path_width_m <= 0 else [
        float(v) for v in np.linspace(-sim.path_width_m / 2, sim.path_width_m / 2, 3)]
    order = [0, 1, 2, 1] if len(lanes) == 3 else [0]
    xs = (0.0, sim.path_length_m)
    b = _Builder((0.0, lanes[0], 0.0), sim.speed_m_s, sim.yaw_rate_rad_s)
    yaw = 0.0
    passes = 0
    for _ in range(laps):
        for lane_i in order:
            end_x = xs[(passes + 1) % 2]
            b.to(b.pose[0], lanes[lane_i], b.pose[2])  # slide onto the lane
            wob = float(rng.uniform(0.08, 0.35)) * (1 if rng.random() < 0.5 else -1)
            b.to(end_x, lanes[lane_i], yaw, wobble=wob, k=int(rng.integers(1, 4)))
            b.pause(float(rng.uniform(0.0, 1.5)))
            turn = math.pi if passes % 2 == 0 else -math.pi
            if rng.random() < 0.3:
                turn = -turn
            yaw += turn
            b.to(end_x, lanes[lane_i], yaw)
            passes += 1
    # close the lap: back to the first lane at the start, facing +x
    b.to(b.pose[0], lanes[0], b.pose[2])
    if passes % 2 == 1:
        b.to(0.0, lanes[0], b.pose[2])
    b.to(0.0, lanes[0], round(b.pose[2] / (2 * math.pi)) * 2 * math.pi)
    return Route(b.segments)


def loop(sim: SimConfig, rng: np.random.Generator, laps: int = 20) -> Route:
    """Round the path's rectangle counter-clockwise, facing the direction of travel."""
    hw = sim.path_width_m / 2
    corners = [(sim.path_length_m, -hw), (sim.path_length_m, hw), (0.0, hw), (0.0, -hw)]
    b = _Builder((0.0, -hw, 0.0), sim.speed_m_s, sim.yaw_rate_rad_s)
    yaw = 0.0
    for _ in range(laps):
        for x, y in corners:
            wob = float(rng.uniform(0.0, 0.25)) if abs(x - b.pose[0]) > 1.0 else 0.0
            b.to(x, y, yaw, wobble=wob, k=int(rng.integers(1, 3)))
            yaw += math.pi / 2
            b.to(x, y, yaw)
    return Route(b.segments)


def make_route(sim: SimConfig) -> Route | None:
    """The route ``sim.route`` names (``None`` for ``none``), deterministic for ``sim.seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([sim.seed, 0x2007E]))
    if sim.route == "shuttle":
        return shuttle(sim, rng)
    if sim.route == "loop":
        return loop(sim, rng)
    return None
