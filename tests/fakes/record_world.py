"""A tiny simulated robot for recorder/dataset tests (independent of ``youbotloc.sim``).

The robot drives a circle at constant speed; its PC's clock is a :class:`DriftingClock` ahead
of the host clock. The base stamps encoder reads on that remote clock (like the real youBot PC)
and carries the true pose on the host clock; the camera (a ``ThreadedCamera``) renders a frame
whose brightness encodes the true x, so images are distinguishable; the fake SNTP client
measures the remote clock exactly as an NTP exchange with zero network delay would.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from youbotloc.clock import NS_PER_S, DriftingClock, VirtualClock
from youbotloc.config import Config, default_config
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.interfaces import ArmDriver, BaseDriver, Camera
from youbotloc.timesync.client import Measurement
from youbotloc.types import BaseSample, JointState, Odometry, Pose2D, WheelState

if TYPE_CHECKING:
    from youbotloc.record.drive import DriveLeg
    from youbotloc.record.recorder import StatusCallback
    from youbotloc.writers import FileSystem

VIEWING_Q = (2.9496, 0.65, -1.85, 3.25, 2.9234)


class FakeWorld:
    """Circle of ``radius_m`` at ``speed_m_s``; remote clock ``offset_s`` ahead."""

    def __init__(self, *, start_ns: int = 1_000 * NS_PER_S, offset_s: float = 0.35,
                 drift_ppm: float = 20.0, radius_m: float = 2.0, speed_m_s: float = 0.5,
                 odom_scale: float = 1.0) -> None:
        self.clock = VirtualClock(start_ns)
        self.t0 = start_ns
        self.remote = DriftingClock(self.clock, offset_ns=int(offset_s * NS_PER_S),
                                    drift_ppm=drift_ppm, epoch_ns=start_ns)
        self.radius = radius_m
        self.speed = speed_m_s
        self.odom_scale = odom_scale

    def pose(self, t_host_ns: int) -> Pose2D:
        a = self.speed / self.radius * (t_host_ns - self.t0) / NS_PER_S
        return Pose2D(self.radius * math.sin(a), self.radius * (1 - math.cos(a)),
                      math.atan2(math.sin(a), math.cos(a)))


class FakeBase(BaseDriver):
    def __init__(self, world: FakeWorld, *, fail_every: int = 0) -> None:
        self.w = world
        self.n = 0
        self.fail_every = fail_every
        self.commands: list[tuple[float, float, float]] = []

    def read(self) -> BaseSample:
        from youbotloc.errors import DeviceTimeoutError
        self.n += 1
        if self.fail_every and self.n % self.fail_every == 0:
            raise DeviceTimeoutError("fake base: no reply")
        t = self.w.clock.now_ns()
        p = self.w.pose(t)
        tr = self.w.remote.from_base(t)
        k = self.w.odom_scale
        ticks = (self.n, -self.n, self.n, -self.n)
        wheels = WheelState(tr, "remote", ticks, (0.1, -0.1, 0.1, -0.1), (1.0, -1.0, 1.0, -1.0))
        odo = Odometry(tr, "remote", p.x * k, p.y * k, p.yaw, self.w.speed, 0.0,
                       self.w.speed / self.w.radius)
        return BaseSample(wheels, odo, ground_truth=p, ground_truth_t_ns=t,
                          ground_truth_clock=self.w.clock.name)

    def set_velocity(self, vx: float, vy: float, wz: float) -> None:
        self.commands.append((vx, vy, wz))


class FakeArm(ArmDriver):
    def __init__(self, world: FakeWorld, q: Sequence[float] = VIEWING_Q) -> None:
        self.w = world
        self.q = tuple(q)

    def read(self) -> JointState:
        return JointState(self.w.clock.now_ns(), self.w.clock.name, self.q)

    def command_positions(self, q: Sequence[float]) -> None:
        self.q = tuple(q)


class FakeCamera(ThreadedCamera):
    """Frames at ``fps`` in virtual time from open, every ``drop_every``-th lost at the device
    (the first included); the capture thread and the slot are :class:`ThreadedCamera`'s."""

    def __init__(self, world: FakeWorld, *, fps: float = 30.0, width: int = 64,
                 height: int = 48, drop_every: int = 0) -> None:
        super().__init__(None, clock=world.clock)
        self.w = world
        self.period = int(NS_PER_S / fps)
        self.width, self.height = width, height
        self.drop_every = drop_every
        self.fps = fps
        self._t0 = self._k = 0

    def describe(self) -> dict[str, object]:
        return {"plugin": "FakeCamera", "mode": "FAKE", "eye": "left", "width": self.width,
                "height": self.height, "fps": self.fps, "calibration": {"fx": 350.0}}

    def _connect(self) -> None:
        self._t0 = self.w.clock.now_ns()
        self._k = 0

    def _disconnect(self) -> None:
        pass

    def _capture(self) -> Captured | None:
        dropped = 0
        while True:
            k, self._k = self._k, self._k + 1
            t = self._t0 + k * self.period
            if self._pace_until(t):
                return None
            if self.drop_every and k % self.drop_every == 0:
                dropped += 1
                continue
            p = self.w.pose(t)
            img = np.full((self.height, self.width, 3), int(128 + 50 * p.x) % 256, np.uint8)
            img[: self.height // 4, : self.width // 4] = k % 256
            return Captured(img, t, "sim", dropped_before=dropped)


class FakeSntp:
    """Answers like an NTP exchange with the remote clock over a zero-delay network."""

    def __init__(self, world: FakeWorld) -> None:
        self.w = world

    def burst(self, n: int = 4) -> Measurement:
        t = self.w.clock.now_ns()
        r = self.w.remote.from_base(t)
        return Measurement(t1_unix_ns=t, t2_unix_ns=r, t3_unix_ns=r, t4_unix_ns=t, t_mono_ns=t,
                           realtime_minus_mono_ns=0, offset_ns=r - t, delay_ns=0, stratum=1,
                           ref_id="FAKE", server="fake")


def recorder_config(**recorder: Any) -> Config:
    """The default config with the disk thresholds off (tests run on any disk) and overrides.

    ``recorder`` holds :class:`~youbotloc.config.recorder.RecorderConfig` fields of mixed types,
    checked by ``dataclasses.replace`` at run time.
    """
    cfg = default_config()
    opts = {"min_free_disk_mb": 0.0, "stop_free_disk_mb": 0.0, **recorder}
    rc = dataclasses.replace(cfg.recorder, **opts)
    return dataclasses.replace(cfg, recorder=rc)


def record_fake(out: str | Path, duration_s: float | None = 5.0, *,
                world: FakeWorld | None = None, cfg: Config | None = None,
                fs: FileSystem | None = None, base: BaseDriver | None = None,
                camera: Camera | None = None, sync: bool = True,
                stop: threading.Event | None = None,
                drive: str | Sequence[DriveLeg] | None = "none",
                status: StatusCallback | None = None) -> Path:
    """Record a session of the fake world in virtual time; returns the session folder."""
    from youbotloc.record.clocksync import ClockLink
    from youbotloc.record.recorder import Devices, record_session
    from youbotloc.registry import DeviceContext
    w = world or FakeWorld()
    cfg = cfg or recorder_config()
    ctx = DeviceContext(cfg, w.clock)
    link = ClockLink(FakeSntp(w) if sync else None, w.clock, 2.0, 4)
    return record_session(cfg, ctx, out, duration_s, drive=drive, status=status,
                          devices=Devices(base or FakeBase(w), FakeArm(w),
                                          camera or FakeCamera(w)),
                          fs=fs, clock_link=link, stop=stop)
