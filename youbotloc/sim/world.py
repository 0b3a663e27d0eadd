"""The simulated youBot world: the true state of base, arm, clocks and the scene, shared by the
``sim`` plugins of one set-up through :func:`get_world`.

Everything is a function of time on the host clock (``ctx.clock``) and of ``sim.seed``:

* the base either follows the route (analytic poses) or, after the first velocity command, the
  commanded twist (integrated on a fixed 20 ms grid with acceleration limits, stopping when a
  command times out). Wheel angles are integrated on the same grid from the inverse kinematics
  of the true twist, each wheel with its own slip (a fixed bias plus a slowly varying part), so
  odometry integrated from them drifts like a real base's;
* the arm moves each joint toward its target at a limited speed, within the joint limits;
* the youBot PC's clock is a :class:`~youbotloc.clock.DriftingClock` over the host clock.

Queries may go a little back in time (a camera frame captured before the latest base read): the
world keeps the last minute of its grid.
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
import time
import zlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from youbotloc.clock import NS_PER_S, SIM_EPOCH_NS, Clock, DriftingClock, s_to_ns
from youbotloc.config import Config
from youbotloc.config.arm import DEFAULT_POSES, MountConfig
from youbotloc.config.sim import SimConfig
from youbotloc.errors import ConfigError
from youbotloc.geometry import wrap_angle
from youbotloc.sim.ntp import SimNtpTransport
from youbotloc.sim.route import Route, make_route
from youbotloc.sim.scene import Scene, build_scene
from youbotloc.types import Pose2D
from youbotloc.youbot import mecanum
from youbotloc.youbot.kinematics import base_in_world, camera_in_base, mount_from_config
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD
from youbotloc.youbot.mecanum import BaseGeometry

if TYPE_CHECKING:
    from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)

__all__ = ["SIM_EPOCH_NS", "SimWorld", "get_world"]


#: base grid step
STEP_NS = 20_000_000
#: how much history the base keeps for queries back in time
HISTORY_STEPS = 3000
#: linear and angular acceleration limits in velocity-command mode
ACCEL_M_S2 = 1.0
ACCEL_RAD_S2 = 2.0
#: how close the base centre may come to a wall
WALL_MARGIN_M = 0.35
#: each wheel's slip = a fixed bias (std SLIP_BIAS * wheel_slip) plus a part varying with time
#: constant SLIP_TAU_S (std SLIP_VARYING * wheel_slip)
SLIP_BIAS = 0.35
SLIP_VARYING = 0.7
SLIP_TAU_S = 3.0


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode())]))


def _arc(pose: tuple[float, float, float], twist: tuple[float, float, float],
         dt: float) -> tuple[float, float, float]:
    """Exact motion under a constant body twist for ``dt`` seconds (yaw unwrapped)."""
    x, y, a0 = pose
    vx, vy, w = twist
    a1 = a0 + w * dt
    if abs(w) < 1e-9:
        c, s = math.cos(a0), math.sin(a0)
        return x + (c * vx - s * vy) * dt, y + (s * vx + c * vy) * dt, a1
    s0, s1, c0, c1 = math.sin(a0), math.sin(a1), math.cos(a0), math.cos(a1)
    dx = ((s1 - s0) * vx + (c1 - c0) * vy) / w
    dy = ((c0 - c1) * vx + (s1 - s0) * vy) / w
    return x + dx, y + dy, a1


class SimBaseModel:
    """The true motion of the base and its wheels (thread-safe through the world's lock).

    Args:
        sim: the world's parameters (slip, speed, room).
        scene: for the walls.
        route: the route to follow, or ``None`` to stand still until commanded.
        t0_ns: host time at which the route starts.
        geometry: wheel radius, wheelbase, track...
    """

    def __init__(self, sim: SimConfig, scene: Scene, route: Route | None, t0_ns: int,
                 geometry: BaseGeometry | None = None) -> None:
        self.sim = sim
        self.scene = scene
        self.route = route
        self.t0_ns = t0_ns
        self.geometry = geometry or mecanum.DEFAULT_GEOMETRY
        self._rng = _rng(sim.seed, "base.slip")
        self._bias = self._rng.normal(0.0, SLIP_BIAS * sim.wheel_slip, 4)
        self._ou = np.zeros(4)
        self._ou_a = math.exp(-STEP_NS / NS_PER_S / SLIP_TAU_S)
        start = route.start if route is not None else Pose2D(0.0, 0.0, 0.0)
        self.commanded = route is None
        #: grid steps before this one follow the route, later ones the velocity commands
        self._route_until_k = 1 << 62 if route is not None else 0
        self._cmd = (0.0, 0.0, 0.0)
        self._cmd_t_ns = -(1 << 62)
        self.command_timeout_ns = s_to_ns(0.5)
        self._k0 = 0  # grid index of the first kept entry
        self._poses: list[tuple[float, float, float]] = [(start.x, start.y, start.yaw)]
        self._twists: list[tuple[float, float, float]] = []
        self._wvel: list[np.ndarray] = []
        self._angles: list[np.ndarray] = [np.zeros(4)]
        self.distance_m = 0.0

    # -- grid -------------------------------------------------------------------------------
    def _t(self, k: int) -> int:
        return self.t0_ns + k * STEP_NS

    def _route_state(self, t_ns: int) -> tuple[Pose2D, tuple[float, float, float]]:
        assert self.route is not None
        return self.route.state((t_ns - self.t0_ns) / NS_PER_S)

    def _unwrap(self, yaw: float, ref: float) -> float:
        return ref + wrap_angle(yaw - ref)

    def _step(self) -> None:
        """Extend the grid by one step."""
        k = self._k0 + len(self._poses) - 1
        pose = self._poses[-1]
        tk = self._t(k)
        dt = STEP_NS / NS_PER_S
        if k < self._route_until_k:
            _, twist = self._route_state(tk + STEP_NS // 2)
            p1, _ = self._route_state(tk + STEP_NS)
            nxt = (p1.x, p1.y, self._unwrap(p1.yaw, pose[2]))
        else:
            prev = self._twists[-1] if self._twists else (0.0, 0.0, 0.0)
            target = self._cmd if tk - self._cmd_t_ns <= self.command_timeout_ns else (0.0,) * 3
            lim = (ACCEL_M_S2 * dt, ACCEL_M_S2 * dt, ACCEL_RAD_S2 * dt)
            twist = tuple(p + max(-m, min(m, t - p))
                          for p, t, m in zip(prev, target, lim))  # type: ignore[assignment]
            x, y, a = _arc(pose, twist, dt)
            lo_x, hi_x = self.scene.x_range
            lo_y, hi_y = self.scene.y_range
            x = min(max(x, lo_x + WALL_MARGIN_M), hi_x - WALL_MARGIN_M)
            y = min(max(y, lo_y + WALL_MARGIN_M), hi_y - WALL_MARGIN_M)
            nxt = (x, y, a)
        ideal = np.array(mecanum.inverse(twist[0], twist[1], twist[2], self.geometry))
        if self.sim.wheel_slip > 0:
            self._ou = self._ou * self._ou_a + self._rng.normal(
                0.0, SLIP_VARYING * self.sim.wheel_slip * math.sqrt(1 - self._ou_a ** 2), 4)
            measured = ideal * (1.0 + self._bias + self._ou)
        else:
            measured = ideal
        self._twists.append(twist)
        self._wvel.append(measured)
        self._angles.append(self._angles[-1] + measured * dt)
        self._poses.append(nxt)
        self.distance_m += math.hypot(nxt[0] - pose[0], nxt[1] - pose[1])
        if len(self._poses) > 2 * HISTORY_STEPS:
            drop = len(self._poses) - HISTORY_STEPS
            self._k0 += drop
            del self._poses[:drop], self._angles[:drop], self._twists[:drop], self._wvel[:drop]

    def _index(self, t_ns: int) -> int:
        """Grid step containing ``t_ns``, the grid extended to cover it."""
        k = max(0, (t_ns - self.t0_ns) // STEP_NS)
        while self._k0 + len(self._poses) - 1 <= k:
            self._step()
        if k < self._k0:
            log.debug("sim base: query %d ns before the kept history", self._t(self._k0) - t_ns)
            k = self._k0
        return k

    # -- queries ----------------------------------------------------------------------------
    def pose(self, t_ns: int) -> Pose2D:
        """The true base pose at host time ``t_ns``."""
        k = self._index(t_ns)
        if self.route is not None and k < self._route_until_k:
            return self._route_state(max(t_ns, self.t0_ns))[0]
        i = k - self._k0
        frac = max(0, t_ns - self._t(k)) / NS_PER_S
        x, y, a = _arc(self._poses[i], self._twists[i], frac)
        return Pose2D(x, y, wrap_angle(a))

    def wheels(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Wheel angles (rad, as the encoders see them, slip included) and velocities."""
        k = self._index(t_ns)
        i = k - self._k0
        frac = max(0, t_ns - self._t(k)) / NS_PER_S
        return self._angles[i] + self._wvel[i] * frac, self._wvel[i].copy()

    def twist(self, t_ns: int) -> tuple[float, float, float]:
        """The true body twist at ``t_ns``."""
        k = self._index(t_ns)
        return self._twists[k - self._k0]

    def command(self, vx: float, vy: float, wz: float, t_ns: int) -> None:
        """Follow this twist from the next grid step on (until the command times out)."""
        if not self.commanded:
            k_now = self._k0 + len(self._poses) - 1
            self._route_until_k = max(k_now, (t_ns - self.t0_ns) // STEP_NS + 1)
            self.commanded = True
        self._cmd = (float(vx), float(vy), float(wz))
        self._cmd_t_ns = t_ns


class SimArmModel:
    """Five joints moving toward their targets at a limited speed, inside the joint limits.

    The motion since each command is analytic, so a query at any time since the oldest kept
    command is exact, whatever order queries come in.

    Args:
        start: initial joint angles (rad).
        t_ns: host time of the start.
        max_speed_rad_s: per-joint speed limit.
        limits: joint limits (rad); targets are clamped into them.
    """

    def __init__(self, start: Sequence[float], t_ns: int, max_speed_rad_s: float = 1.0,
                 limits: Sequence[tuple[float, float]] = DRIVER_LIMITS_RAD) -> None:
        self.limits = np.array(limits, dtype=float)
        q = self._clamp(np.asarray(start, dtype=float))
        self.speed = float(max_speed_rad_s)
        self._hist: list[tuple[int, np.ndarray, np.ndarray, float]] = [(t_ns, q, q, self.speed)]
        self._times = [t_ns]

    def _clamp(self, q: np.ndarray) -> np.ndarray:
        if q.shape != (5,):
            raise ValueError(f"expected 5 joint angles, got {q.shape}")
        return np.clip(q, self.limits[:, 0], self.limits[:, 1])

    def _at(self, i: int, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        t0, q0, target, speed = self._hist[i]
        dt = max(0, t_ns - t0) / NS_PER_S
        delta = target - q0
        step = np.clip(delta, -speed * dt, speed * dt)
        moving = np.abs(delta - step) > 1e-12
        return q0 + step, np.where(moving, np.sign(delta) * speed, 0.0)

    def state(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles and velocities at host time ``t_ns``."""
        i = max(0, bisect.bisect_right(self._times, t_ns) - 1)
        return self._at(i, t_ns)

    def reset(self, q: Sequence[float] | np.ndarray, t_ns: int) -> None:
        """Put the joints at ``q`` (clamped) at ``t_ns``, standing still: a fresh start."""
        q0 = self._clamp(np.asarray(q, dtype=float))
        self._hist = [(t_ns, q0, q0, self.speed)]
        self._times = [t_ns]

    def target(self) -> np.ndarray:
        return self._hist[-1][2].copy()

    def command(self, q: Sequence[float] | np.ndarray, t_ns: int) -> np.ndarray:
        """Move toward ``q`` from ``t_ns``; returns the (clamped) target."""
        want = np.asarray(q, dtype=float)
        target = self._clamp(want)
        if not np.allclose(target, want):
            log.warning("sim arm: target clamped to the joint limits: %s -> %s",
                        np.round(want, 4).tolist(), np.round(target, 4).tolist())
        t_ns = max(t_ns, self._times[-1])
        q_now, _ = self.state(t_ns)
        self._hist.append((t_ns, q_now, target, self.speed))
        self._times.append(t_ns)
        if len(self._hist) > 256:
            del self._hist[:128], self._times[:128]
        return target

    def stop(self, t_ns: int) -> None:
        """Hold where the joints are now."""
        q_now, _ = self.state(max(t_ns, self._times[-1]))
        self.command(q_now, t_ns)


class SimWorld:
    """The shared true state of one simulated set-up.

    Args:
        sim: the ``sim:`` section.
        clock: the host clock (``ctx.clock``): ground truth and camera frames are stamped on it.
        mount: the camera mount on the gripper.
        arm_start: initial joint angles of the arm (default: the config's ``viewing`` pose).
    """

    def __init__(self, sim: SimConfig, *, clock: Clock, mount: MountConfig | None = None,
                 arm_start: Sequence[float] | None = None) -> None:
        self.sim = sim
        self.clock = clock
        self.mount = mount or MountConfig()
        self._lock = threading.RLock()
        t0 = clock.now_ns()
        self.t0_ns = t0
        self.scene = build_scene(sim)
        self.route = make_route(sim)
        self.base = SimBaseModel(sim, self.scene, self.route, t0)
        self.arm = SimArmModel(arm_start if arm_start is not None else DEFAULT_POSES["viewing"],
                               t0)
        self.t_link5_cam = mount_from_config(self.mount)
        self._cam_cache: tuple[bytes, np.ndarray] | None = None
        self._transports = 0
        # The youBot PC keeps Unix time. A virtual host clock already reads Unix time (it starts
        # at SIM_EPOCH_NS); a real monotonic one does not, so add its distance to CLOCK_REALTIME.
        to_unix = 0
        if not clock.is_virtual and clock.now_ns() < SIM_EPOCH_NS // 2:
            to_unix = time.clock_gettime_ns(time.CLOCK_REALTIME) - clock.now_ns()
        self.host_to_unix_ns = to_unix
        self.remote_clock = DriftingClock(
            clock, offset_ns=s_to_ns(sim.remote_clock_offset_s) + to_unix,
            drift_ppm=sim.remote_clock_drift_ppm, epoch_ns=t0)
        erng = _rng(sim.seed, "exposure")
        self._exposure = [(float(erng.uniform(6.0, 60.0)), float(erng.uniform(0, 2 * math.pi)),
                           w) for w in (0.5, 0.3, 0.2)]

    @classmethod
    def from_config(cls, cfg: Config, clock: Clock) -> SimWorld:
        """The world for a whole set-up: its ``sim`` and ``camera_mount`` sections; the arm
        starts in the sim arm's ``start_pose`` (default ``viewing``)."""
        start = "viewing"
        if cfg.arm.plugin == "sim":
            start = str(cfg.arm.params.get("start_pose", start))
        if start not in cfg.arm_poses:
            raise ConfigError(f"arm.params.start_pose: unknown pose {start!r} (arm_poses has: "
                              f"{', '.join(sorted(cfg.arm_poses))})")
        return cls(cfg.sim, clock=clock, mount=cfg.camera_mount, arm_start=cfg.arm_poses[start])

    @property
    def lock(self) -> threading.RLock:
        """Held while reading or changing the true state."""
        return self._lock

    def rng(self, name: str) -> np.random.Generator:
        """An independent generator for one consumer (deterministic for ``sim.seed``)."""
        return _rng(self.sim.seed, name)

    # -- truth ------------------------------------------------------------------------------
    def base_pose(self, t_ns: int | None = None) -> Pose2D:
        """The true base pose at host time ``t_ns`` (default now)."""
        with self._lock:
            return self.base.pose(self.clock.now_ns() if t_ns is None else t_ns)

    def arm_q(self, t_ns: int | None = None) -> np.ndarray:
        """The true joint angles at host time ``t_ns`` (default now)."""
        with self._lock:
            return self.arm.state(self.clock.now_ns() if t_ns is None else t_ns)[0]

    def camera_pose(self, t_ns: int, eye_offset_m: float = 0.0) -> np.ndarray:
        """``T_world_cam`` (optical frame) at host time ``t_ns``; ``eye_offset_m`` moves along
        the camera's x axis (the right eye of a stereo pair)."""
        with self._lock:
            pose = self.base.pose(t_ns)
            q = self.arm.state(t_ns)[0]
        key = q.tobytes()
        cached = self._cam_cache
        if cached is None or cached[0] != key:  # the arm mostly stands still: reuse its FK
            cached = self._cam_cache = (key, camera_in_base(q, self.t_link5_cam))
        t = base_in_world(pose) @ cached[1]
        if eye_offset_m:
            t = t.copy()
            t[:3, 3] += t[:3, 0] * eye_offset_m
        return t

    def exposure(self, t_ns: int) -> float:
        """The camera's exposure gain at ``t_ns``: slow swings of ``sim.exposure_variation``."""
        ts = (t_ns - self.t0_ns) / NS_PER_S
        v = sum(w * math.sin(2 * math.pi * ts / period + phase)
                for period, phase, w in self._exposure)
        return 1.0 + self.sim.exposure_variation * v

    def true_offset_ns(self, t_host_ns: int | None = None) -> int:
        """Remote clock minus host clock at ``t_host_ns`` (what timesync should measure; with a
        real monotonic host clock this includes the monotonic-to-Unix distance)."""
        t = self.clock.now_ns() if t_host_ns is None else t_host_ns
        return self.remote_clock.from_base(t) - t

    def ntp_transport(self) -> SimNtpTransport:
        """A transport that answers SNTP requests as the youBot PC would."""
        with self._lock:
            n = self._transports
            self._transports += 1
        return SimNtpTransport(self, self.rng(f"ntp.{n}"))


def get_world(ctx: DeviceContext) -> SimWorld:
    """The set-up's one :class:`SimWorld` (made on first use, shared by every sim plugin)."""
    return ctx.shared("sim.world", lambda: SimWorld.from_config(ctx.config, ctx.clock))
