"""Two cameras with an outage, on the virtual clock, for the recorder's gap records.

* :class:`UnpluggedCamera` is a real :class:`ThreadedCamera` backend: frames on a fixed grid,
  and from ``lose_at_s`` for ``down_s`` the device is gone (a capture raises
  :class:`DeviceIOError`, as V4L2 does when the cable is pulled, and connecting fails), so the
  base class's own reconnect, events and ``gap_before_ns`` run.
* :class:`StallingCamera` is a bare third-party :class:`Camera` that keeps the interface's
  defaults (``reports_events = False``, no events, never finished): in the same window it
  simply has no frames.
"""

from __future__ import annotations

import numpy as np

from youbotloc.clock import NS_PER_S, Clock, s_to_ns
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.errors import DeviceIOError
from youbotloc.interfaces import Camera, CameraStats
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame


class _Outage:
    def __init__(self, clock: Clock, fps: int, lose_at_s: float, down_s: float) -> None:
        self.period = NS_PER_S // fps
        self.t0 = clock.now_ns()
        self.lose_at = self.t0 + s_to_ns(lose_at_s)
        self.back_at = self.lose_at + s_to_ns(down_s)

    def down(self, t_ns: int) -> bool:
        return self.lose_at <= t_ns < self.back_at


def _image(seq: int) -> np.ndarray:
    return np.full((24, 32, 3), seq % 256, np.uint8)


class UnpluggedCamera(ThreadedCamera):
    """Frames every ``1/fps`` s from the clock's time at construction; unplugged in
    ``[lose_at_s, lose_at_s + down_s)``. Reconnect backoff 0.25 s doubling to 1 s."""

    def __init__(self, ctx: DeviceContext, *, fps: int = 25, lose_at_s: float = 2.0,
                 down_s: float = 1.5) -> None:
        super().__init__(ctx)
        self.o = _Outage(self.clock, fps, lose_at_s, down_s)
        self._reconnect = True
        self._backoff = (0.25, 1.0, 2.0)
        self._next = self.o.t0
        self._n = 0

    def describe(self) -> dict[str, object]:
        return {"plugin": "UnpluggedCamera", "mode": "FAKE", "width": 32, "height": 24,
                "fps": NS_PER_S / self.o.period}

    def _connect(self) -> None:
        now = self.clock.now_ns()
        if self.o.down(now):
            raise DeviceIOError("no such device")
        self._next = max(self._next, now)

    def _capture(self) -> Captured | None:
        if self._sleep_until(self._next):
            return None  # closed
        t = self._next
        if self.o.down(t):
            raise DeviceIOError("camera unplugged")
        self._next += self.o.period
        self._n += 1
        return Captured(_image(self._n), t, "sim")

    def _disconnect(self) -> None:
        pass


class StallingCamera(Camera):
    """The same frames and outage, from a plugin that reports no events (the interface's
    ``pop_events`` and ``finished``): in the outage :meth:`latest` just waits and returns
    ``None``."""

    def __init__(self, clock: Clock, *, fps: int = 25, lose_at_s: float = 2.0,
                 down_s: float = 1.5) -> None:
        self.clock = clock
        self.o = _Outage(clock, fps, lose_at_s, down_s)
        self._next = self.o.t0
        self.seq = -1
        self._stats = CameraStats()

    def describe(self) -> dict[str, object]:
        return {"plugin": "StallingCamera", "mode": "FAKE", "width": 32, "height": 24}

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        deadline = self.clock.now_ns() + s_to_ns(timeout_s)
        while self.o.down(self._next):
            self._next += self.o.period
        if self._next > deadline:
            self.clock.sleep_until_ns(deadline)
            return None
        self.clock.sleep_until_ns(self._next)
        t, self._next = self._next, self._next + self.o.period
        self.seq += 1
        self._stats.new += 1
        return Frame(t, self.clock.name, self.seq, _image(self.seq), "sim")

    @property
    def stats(self) -> CameraStats:
        return self._stats
