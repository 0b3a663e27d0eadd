"""Clocks, injected everywhere a time is read or waited for.

Time is an ``int`` of nanoseconds and every clock has a name, which travels with each stamp
(``Stamped.clock``). Drivers never call ``time.time()``: they get a :class:`Clock`.

* :class:`MonotonicClock` is ``CLOCK_MONOTONIC``: the clock of V4L2 buffer timestamps and of
  every local stamp youbotloc stores (``host_mono``).
* :class:`RealtimeClock` is ``CLOCK_REALTIME``: the clock NTP compares (``host_realtime``).
* :class:`VirtualClock` is driven by code: tests advance it by hand, and the simulation runs
  faster than real time because a sleeping thread makes it jump to the next wake-up.
* :class:`DriftingClock` is another clock seen through an offset and a drift: the simulated
  youBot PC's clock.
"""

from __future__ import annotations

import abc
import contextlib
import threading
import time
from collections.abc import Iterator

HOST_MONO = "host_mono"
HOST_REALTIME = "host_realtime"
REMOTE = "remote"

NS_PER_S = 1_000_000_000
#: 2026-01-01T00:00:00Z in Unix nanoseconds: where the simulated world's virtual host clock
#: starts, so that it doubles as a realtime (Unix) clock.
SIM_EPOCH_NS = 1_767_225_600 * NS_PER_S


def s_to_ns(seconds: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded."""
    return int(round(seconds * NS_PER_S))


def ns_to_s(ns: int) -> float:
    """Integer nanoseconds to float seconds."""
    return ns / NS_PER_S


def utc_now_iso(t_realtime_ns: int | None = None) -> str:
    """UTC wall time as ISO 8601 to the second (``2026-01-01T00:00:00Z``): the one stamp that
    files record for people to read (``created_utc``, ``built_utc``...). ``t_realtime_ns``:
    a ``host_realtime`` reading to format (default: now)."""
    t_s = int(time.time()) if t_realtime_ns is None else t_realtime_ns // NS_PER_S
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_s))


class Clock(abc.ABC):
    """A named source of integer-nanosecond time that can also be slept on."""

    name: str

    @abc.abstractmethod
    def now_ns(self) -> int:
        """The current time on this clock."""

    @abc.abstractmethod
    def sleep_until_ns(self, t_ns: int) -> None:
        """Block until this clock reads at least ``t_ns``."""

    def sleep_ns(self, dt_ns: int) -> None:
        """Block for ``dt_ns`` on this clock."""
        self.sleep_until_ns(self.now_ns() + max(0, dt_ns))

    def sleep(self, seconds: float) -> None:
        """Block for ``seconds`` on this clock."""
        self.sleep_ns(s_to_ns(seconds))

    @property
    def is_virtual(self) -> bool:
        """True when time does not pass by itself (tests, simulation)."""
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class _SystemClock(Clock):
    _clock_id: int

    def now_ns(self) -> int:
        return time.clock_gettime_ns(self._clock_id)

    def sleep_until_ns(self, t_ns: int) -> None:
        while True:
            remaining = t_ns - self.now_ns()
            if remaining <= 0:
                return
            time.sleep(remaining / NS_PER_S)


class MonotonicClock(_SystemClock):
    """``CLOCK_MONOTONIC``, the host clock of every local stamp."""

    def __init__(self, name: str = HOST_MONO) -> None:
        self.name = name
        self._clock_id = time.CLOCK_MONOTONIC


class RealtimeClock(_SystemClock):
    """``CLOCK_REALTIME`` (Unix epoch), the clock NTP compares."""

    def __init__(self, name: str = HOST_REALTIME) -> None:
        self.name = name
        self._clock_id = time.CLOCK_REALTIME


class VirtualClock(Clock):
    """A clock that only moves when told to, or when every participant is asleep.

    Tests call :meth:`advance` or :meth:`set`. For a simulation with several threads, each
    thread that takes part enters :meth:`participant`; when all participants are blocked in
    :meth:`sleep_until_ns`, time jumps to the earliest wake-up. That makes a recording of an
    hour in virtual time take only as long as its computation. A thread that is not a
    participant sleeping while there are no participants advances the clock itself.

    Args:
        start_ns: the initial reading.
        name: the clock's name (the simulation names it after the host clock it stands in for).
    """

    def __init__(self, start_ns: int = 0, *, name: str = HOST_MONO) -> None:
        self.name = name
        self._now = int(start_ns)
        self._cond = threading.Condition()
        self._participants = 0
        self._sleepers: dict[int, int] = {}  # thread ident -> wake time
        self._closed = False

    @property
    def is_virtual(self) -> bool:
        return True

    def now_ns(self) -> int:
        with self._cond:
            return self._now

    def set(self, t_ns: int) -> None:
        """Jump to ``t_ns`` (never backwards)."""
        with self._cond:
            if t_ns < self._now:
                raise ValueError(f"virtual clock cannot go back from {self._now} to {t_ns}")
            self._now = int(t_ns)
            self._cond.notify_all()

    def advance(self, dt_ns: int) -> None:
        """Move forward by ``dt_ns``."""
        if dt_ns < 0:
            raise ValueError("virtual clock cannot go back")
        with self._cond:
            self._now += int(dt_ns)
            self._cond.notify_all()

    @contextlib.contextmanager
    def participant(self) -> Iterator[None]:
        """Take part in time advancement for the duration of the block (one per thread)."""
        with self._cond:
            self._participants += 1
        try:
            yield
        finally:
            with self._cond:
                self._participants -= 1
                self._maybe_jump()
                self._cond.notify_all()

    def release(self) -> None:
        """Wake every sleeper for good (shutdown): sleeps return immediately from now on."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _maybe_jump(self) -> None:
        if self._sleepers and len(self._sleepers) >= self._participants:
            earliest = min(self._sleepers.values())
            if earliest > self._now:
                self._now = earliest
            self._cond.notify_all()

    def sleep_until_ns(self, t_ns: int) -> None:
        ident = threading.get_ident()
        with self._cond:
            if self._participants == 0:
                if t_ns > self._now:
                    self._now = int(t_ns)
                    self._cond.notify_all()
                return
            self._sleepers[ident] = int(t_ns)
            try:
                while self._now < t_ns and not self._closed:
                    self._maybe_jump()
                    if self._now >= t_ns:
                        break
                    self._cond.wait(timeout=0.5)
            finally:
                del self._sleepers[ident]
                self._cond.notify_all()


class DriftingClock(Clock):
    """Another clock read through a fixed offset and a linear drift.

    ``now = base.now + offset_ns + drift_ppm * 1e-6 * (base.now - epoch_ns)``. Used for the
    simulated youBot PC, whose clock is ahead of (positive offset) and runs faster than
    (positive drift) the Jetson's.
    """

    def __init__(
        self, base: Clock, *, offset_ns: int, drift_ppm: float = 0.0, epoch_ns: int | None = None,
        name: str = REMOTE,
    ) -> None:
        self.name = name
        self.base = base
        self.offset_ns = int(offset_ns)
        self.drift_ppm = float(drift_ppm)
        self.epoch_ns = base.now_ns() if epoch_ns is None else int(epoch_ns)

    @property
    def is_virtual(self) -> bool:
        return self.base.is_virtual

    def from_base(self, t_base_ns: int) -> int:
        """This clock's reading at the base clock's time ``t_base_ns``."""
        elapsed = t_base_ns - self.epoch_ns
        return t_base_ns + self.offset_ns + int(round(elapsed * self.drift_ppm * 1e-6))

    def to_base(self, t_ns: int) -> int:
        """The base clock's time at which this clock reads ``t_ns`` (the true correction)."""
        scale = 1.0 + self.drift_ppm * 1e-6
        return self.epoch_ns + int(round((t_ns - self.offset_ns - self.epoch_ns) / scale))

    def now_ns(self) -> int:
        return self.from_base(self.base.now_ns())

    def sleep_until_ns(self, t_ns: int) -> None:
        self.base.sleep_until_ns(self.to_base(t_ns))


def interval_clock(clock: Clock) -> Clock:
    """The clock to pace loops and measure timeouts on, next to stamps read on ``clock``.

    A virtual clock is its own (tests and the simulation drive it); any other clock gives
    :class:`MonotonicClock`, because a realtime clock (``RealtimeClock``, the shim's
    ``remote`` stamps) can be stepped by NTP, and a step back must not stretch a sleep or a
    command timeout.
    """
    return clock if clock.is_virtual else MonotonicClock()


def participation(clock: Clock) -> contextlib.AbstractContextManager[None]:
    """Take part in virtual time for the ``with`` block, when ``clock`` is virtual.

    Every thread that waits on a :class:`VirtualClock` while others move it must be a
    :meth:`VirtualClock.participant`, or time races ahead of it. This finds the virtual clock
    under ``clock`` (through :attr:`DriftingClock.base`) and enters its ``participant()``; on a
    real clock it does nothing. The one implementation of "join virtual time if the clock is
    virtual".
    """
    c: Clock | None = clock
    while c is not None and c.is_virtual:
        if isinstance(c, VirtualClock):
            return c.participant()
        c = c.base if isinstance(c, DriftingClock) else None
    return contextlib.nullcontext()


def sleep_until_or_stop(clock: Clock, t_ns: int, stop: threading.Event) -> bool:
    """Sleep on ``clock`` until it reads ``t_ns``, unless ``stop`` is set first.

    Returns ``True`` when stopped. On a real clock the wait wakes as soon as ``stop`` is set; a
    virtual clock is slept on directly (it jumps to the wake-up once every participant is
    asleep), and ``stop`` is checked when it returns. The one cancellable sleep of the package.
    """
    if clock.is_virtual:
        if not stop.is_set():
            clock.sleep_until_ns(t_ns)
        return stop.is_set()
    while True:
        remaining = t_ns - clock.now_ns()
        if remaining <= 0:
            return stop.is_set()
        if stop.wait(remaining / NS_PER_S):
            return True


class Rate:
    """Runs a loop at a fixed period on a clock, without accumulating drift.

    ``Rate(clock, 100.0)``; call :meth:`sleep` once per iteration. Overruns are counted and the
    schedule restarts from now instead of bursting to catch up.
    """

    def __init__(self, clock: Clock, hz: float) -> None:
        if hz <= 0:
            raise ValueError("rate must be positive")
        self.clock = clock
        self.period_ns = s_to_ns(1.0 / hz)
        self._next = clock.now_ns() + self.period_ns
        self.overruns = 0

    def sleep(self) -> None:
        now = self.clock.now_ns()
        if now > self._next:
            self.overruns += 1
            self._next = now + self.period_ns
            return
        self.clock.sleep_until_ns(self._next)
        self._next += self.period_ns


class StampGaps:
    """Finds the gaps in a stream of samples from their stamps (all on one clock).

    ``step(t_ns)`` takes each sample's stamp in turn and returns ``(before, after)``, the stamps
    either side, when the stream went silent for longer than ``gap_s`` in between (a link that
    dropped, a device that stalled), else ``None``. A stamp that is not later than the last one
    is ignored. The stamps are the source's own, so a gap is measured on its clock (the youBot
    PC's for the shim), whenever the reader got around to reading. The one gap detector of
    sample streams: the recorder's base and arm, the runtime's odometry.
    """

    def __init__(self, gap_s: float) -> None:
        if not gap_s > 0:
            raise ValueError(f"gap_s must be positive, got {gap_s!r}")
        self.gap_ns = s_to_ns(gap_s)
        self.last_ns: int | None = None
        #: gaps found so far, and the longest (ns)
        self.count = 0
        self.longest_ns = 0

    def step(self, t_ns: int) -> tuple[int, int] | None:
        """The gap that ends at this sample, if any (see the class)."""
        last = self.last_ns
        if last is not None and t_ns <= last:
            return None
        self.last_ns = t_ns
        if last is None or t_ns - last <= self.gap_ns:
            return None
        self.count += 1
        self.longest_ns = max(self.longest_ns, t_ns - last)
        return last, t_ns
