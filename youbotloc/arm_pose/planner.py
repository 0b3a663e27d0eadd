"""One synchronised, speed- and acceleration-limited trajectory for all arm joints.

Pure. Every joint follows the same normalised profile ``s(t)`` from 0 to 1 (a trapezoid in
velocity: accelerate, cruise, decelerate), so ``q(t) = q0 + s(t) * (q1 - q0)``: the joints start
and finish together, the path is a straight line in joint space (it never leaves the box spanned
by start and target, so a target inside the limits keeps the whole path inside them), and no
joint exceeds its speed or acceleration limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def _per_joint(value: float | Sequence[float], n: int, what: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{what} must be positive and finite, got {value!r}")
    return arr


@dataclass(frozen=True)
class Trajectory:
    """A planned move. Times in seconds from the start of the move.

    Attributes:
        q0: start angles (rad).
        q1: target angles (rad).
        duration_s: total time of the move.
        accel_time_s: time spent accelerating (and, symmetrically, decelerating).
        s_speed: the cruise speed of the normalised profile (1/s).
        s_accel: the acceleration of the normalised profile (1/s^2).
    """

    q0: tuple[float, ...]
    q1: tuple[float, ...]
    duration_s: float
    accel_time_s: float
    s_speed: float
    s_accel: float

    @property
    def delta(self) -> np.ndarray:
        """``q1 - q0`` per joint."""
        return np.asarray(self.q1) - np.asarray(self.q0)

    @property
    def peak_speed_rad_s(self) -> tuple[float, ...]:
        """Each joint's highest speed along the move."""
        return tuple(float(v) for v in np.abs(self.delta) * self.s_speed)

    def progress(self, t_s: float | np.ndarray) -> np.ndarray:
        """The normalised position ``s(t)`` in ``[0, 1]``, vectorised over ``t_s``."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        if self.duration_s <= 0.0:
            return np.ones_like(t)
        ta, a, v, total = self.accel_time_s, self.s_accel, self.s_speed, self.duration_s
        rising = 0.5 * a * t ** 2
        cruise = 0.5 * a * ta ** 2 + v * (t - ta)
        falling = 1.0 - 0.5 * a * (total - t) ** 2
        s = np.where(t < ta, rising, np.where(t <= total - ta, cruise, falling))
        return np.clip(s, 0.0, 1.0)

    def velocity_scale(self, t_s: float | np.ndarray) -> np.ndarray:
        """``ds/dt`` at ``t_s`` (multiply by :attr:`delta` for joint speeds)."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        ta, a, total = self.accel_time_s, self.s_accel, self.duration_s
        return np.where(t < ta, a * t, np.where(t <= total - ta, self.s_speed, a * (total - t)))

    def sample(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint angles at ``t_s``: shape ``(5,)`` for a scalar time, ``(n, 5)`` for ``n`` times."""
        s = self.progress(t_s)
        return np.asarray(self.q0) + s[..., None] * self.delta


def plan_move(q0: Sequence[float], q1: Sequence[float], max_speed_rad_s: float | Sequence[float],
              max_accel_rad_s2: float | Sequence[float]) -> Trajectory:
    """Plan the fastest synchronised move from ``q0`` to ``q1`` within the limits.

    Args:
        q0: start angles, radians.
        q1: target angles, radians (same length).
        max_speed_rad_s: speed limit, one for all joints or one per joint.
        max_accel_rad_s2: acceleration limit, one for all joints or one per joint.

    Returns:
        The trajectory; zero duration when ``q0 == q1``.
    """
    a0 = np.asarray(q0, dtype=float)
    a1 = np.asarray(q1, dtype=float)
    if a0.shape != a1.shape or a0.ndim != 1:
        raise ValueError(f"start and target must be equal-length vectors, got {a0.shape} "
                         f"and {a1.shape}")
    if not (np.all(np.isfinite(a0)) and np.all(np.isfinite(a1))):
        raise ValueError("start and target angles must be finite")
    n = a0.shape[0]
    vmax = _per_joint(max_speed_rad_s, n, "max speed")
    amax = _per_joint(max_accel_rad_s2, n, "max acceleration")
    dist = np.abs(a1 - a0)
    moving = dist > 1e-12
    start, target = tuple(float(x) for x in a0), tuple(float(x) for x in a1)
    if not np.any(moving):
        return Trajectory(start, target, 0.0, 0.0, 0.0, 0.0)
    # the normalised profile's limits: the tightest joint decides
    vs = float(np.min(vmax[moving] / dist[moving]))
    as_ = float(np.min(amax[moving] / dist[moving]))
    if vs * vs / as_ >= 1.0:  # never reaches cruise speed: triangle profile
        ta = math.sqrt(1.0 / as_)
        return Trajectory(start, target, 2.0 * ta, ta, as_ * ta, as_)
    ta = vs / as_
    return Trajectory(start, target, ta + 1.0 / vs, ta, vs, as_)
