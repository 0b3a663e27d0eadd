"""The shared camera machinery: :class:`ThreadedCamera` (capture thread, newest-frame slot,
statistics, reconnect with backoff, gap bookkeeping, events) and its records
(:class:`~youbotloc.interfaces.CameraEvent` is the interface's, named here too).

A backend implements three hooks: ``_connect()``, ``_capture()`` (one frame) and
``_disconnect()``. Capture times (``Frame.t_ns``) are on ``ctx.clock``. A backend that makes
its frames at times it knows in advance (a simulation, a test camera) waits for each with
:meth:`ThreadedCamera._pace_until`, so a consumer in virtual time wakes exactly then.

Frame ``meta`` keys set here: ``age_ns`` (capture to hand-out), ``t_dequeue_ns`` and
``gap_before_ns`` (first frame after a reconnect: time since the last frame before the loss).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from youbotloc.clock import Clock, participation, s_to_ns, sleep_until_or_stop
from youbotloc.errors import DeviceIOError, YoubotlocError
from youbotloc.interfaces import Camera, CameraEvent, CameraStats
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame

log = logging.getLogger(__name__)

__all__ = ["CameraEvent", "Captured", "CaptureStats", "Eye", "ThreadedCamera"]

Eye = Literal["left", "right"]


@dataclass
class CaptureStats(CameraStats):
    """:class:`CameraStats` plus what a capture thread can tell.

    Attributes:
        skipped: frames captured but replaced by a newer one before any consumer took them
            (with :meth:`ThreadedCamera.hold`: that left the held frames untaken).
        read_errors: failed reads (each one; a run of them means unplugged).
        decode_errors: buffers that were not a whole frame (counted in ``dropped`` too).
        gaps: reconnects after which frames flowed again; ``gap_ns_total`` their summed length.
        connected: the device is open now.
        stamps_v4l2 / stamps_dequeue: frames stamped from each source.
        stamp_fallbacks: buffer timestamps refused as implausible (then the dequeue time).
        last_error: the latest problem, for status lines.
    """

    skipped: int = 0
    read_errors: int = 0
    decode_errors: int = 0
    gaps: int = 0
    gap_ns_total: int = 0
    connected: bool = False
    stamps_v4l2: int = 0
    stamps_dequeue: int = 0
    stamp_fallbacks: int = 0
    last_error: str = ""


@dataclass(frozen=True)
class Captured:
    """What a backend's ``_capture()`` hands the base class for one frame."""

    image: np.ndarray
    t_ns: int
    stamp_source: str
    right: np.ndarray | None = None
    dropped_before: int = 0
    duplicate: bool = False
    meta: dict[str, Any] = field(default_factory=dict)


class ThreadedCamera(Camera):
    """Base of the cameras here: a capture thread feeding a newest-frame slot.

    Subclasses implement ``_connect()`` (open and configure; raise a
    :class:`~youbotloc.errors.YoubotlocError` with a clear message), ``_capture()`` (block for
    one frame; return ``None`` at the end of a finite source; raise
    :class:`~youbotloc.errors.DeviceIOError` when the device is lost) and ``_disconnect()``.
    They set ``_reconnect`` / backoff attributes to get reconnects, and ``_lockstep`` to make the
    producer wait until each frame was taken (replay as fast as possible). A ``_capture()``
    that knows when its next frame is due waits for it with :meth:`_pace_until`.

    In virtual time (``ctx.clock.is_virtual``) the capture thread takes part in the clock
    (:meth:`~youbotloc.clock.VirtualClock.participant`) from before :meth:`open` returns, and
    waits by sleeping on it; so does :meth:`latest`, so a consumer that is a participant lets
    time move while it waits: up to the frame announced by :meth:`_pace_until`, else in steps
    of :attr:`VIRTUAL_POLL_NS`.

    Args:
        ctx: the device context; its clock stamps the frames. ``None`` only with ``clock``.
        clock: a clock to use instead of ``ctx.clock`` (test and bench cameras with no
            context).
    """

    #: every threaded camera reports its losses and reconnects (:meth:`pop_events`).
    reports_events = True
    #: how long a virtual-time waiter sleeps between looks at the slot (ns, on the clock).
    VIRTUAL_POLL_NS = 2_000_000
    #: wall seconds :meth:`close` waits for the capture thread.
    JOIN_TIMEOUT_S = 5.0

    def __init__(self, ctx: DeviceContext | None, *, clock: Clock | None = None) -> None:
        if clock is None:
            if ctx is None:
                raise TypeError(f"{type(self).__name__}: give a device context or a clock")
            clock = ctx.clock
        self.ctx = ctx
        self.clock: Clock = clock
        self._cond = threading.Condition()
        self._frame: Frame | None = None  # the newest; also the last of _held
        self._held: deque[Frame] = deque(maxlen=1)  # the frames next_frame can still give
        self._seq = -1
        self._taken = -1
        self._stats = CaptureStats()
        self._events: deque[CameraEvent] = deque(maxlen=1000)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._fatal: BaseException | None = None
        self._finished = False
        self._gap_from_ns: int | None = None
        self._last_t_ns: int | None = None
        self._reconnect = False
        self._backoff = (0.5, 5.0, 2.0)  # initial s, max s, factor
        self._lockstep = False
        self._due_ns: int | None = None  # the capture time _pace_until waits for
        self._joined = threading.Event()  # the capture thread takes part in the clock

    # --- hooks -------------------------------------------------------------------------------
    def _connect(self) -> None:
        raise NotImplementedError

    def _capture(self) -> Captured | None:
        raise NotImplementedError

    def _disconnect(self) -> None:
        raise NotImplementedError

    # --- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Connect (errors raise here, with the reason) and start the capture thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._fatal = None
        self._finished = False
        with self._cond:
            self._frame = None  # a reopened camera hands out no frame from before
            self._held.clear()
            self._due_ns = None
        self._connect()
        self._stats.connected = True
        self._joined.clear()
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__}-capture",
                                        daemon=True)
        self._thread.start()
        # in virtual time the thread must take part before the caller's next sleep, or the
        # clock could jump past the first frames
        self._joined.wait(self.JOIN_TIMEOUT_S)

    def close(self) -> None:
        """Stop the capture thread and release the device; safe to call twice."""
        thread, self._thread = self._thread, None
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if thread is not None:
            self._join(thread)
            if thread.is_alive():
                log.warning("%s: capture thread did not stop within %.0f s; leaving the device "
                            "open", type(self).__name__, self.JOIN_TIMEOUT_S)
                return
        self._disconnect_quietly()
        self._stats.connected = False

    def _join(self, thread: threading.Thread) -> None:
        if not self.clock.is_virtual:
            thread.join(self.JOIN_TIMEOUT_S)
            return
        # The thread may be asleep on the virtual clock: sleeping here lets time move on.
        deadline = time.monotonic() + self.JOIN_TIMEOUT_S  # wall time, a bound only
        while thread.is_alive() and time.monotonic() < deadline:
            thread.join(0.005)
            if thread.is_alive():
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS)

    def _disconnect_quietly(self) -> None:
        try:
            self._disconnect()
        except Exception as err:  # releasing a lost device may fail; say so only
            log.debug("%s: release failed: %s", type(self).__name__, err)

    # --- consumer side -----------------------------------------------------------------------
    def hold(self, frames: int) -> None:
        """Keep the last ``frames`` frames for :meth:`next_frame` (the frames held now stay)."""
        if not 1 <= frames <= 10000:
            raise ValueError(f"hold: {frames} frames (1 to 10000)")
        with self._cond:
            self._held = deque(self._held, maxlen=frames)

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
        """The newest frame with ``seq > newer_than``, waiting up to ``timeout_s`` on the
        driver's clock; ``None`` on timeout or at the end of a finite source.

        Raises:
            DeviceIOError: the camera was never opened.
            YoubotlocError: the capture thread stopped on an error it cannot recover from.
        """
        return self._take(timeout_s, newer_than, oldest=False)

    def next_frame(self, timeout_s: float = 1.0, *, after: int = -1) -> Frame | None:
        """The oldest held frame with ``seq > after`` (see :meth:`hold`), waiting as
        :meth:`latest` does; frames that left the held ones untaken are ``stats.skipped``."""
        return self._take(timeout_s, after, oldest=True)

    def _on_request(self) -> None:
        """Hook: a consumer asks for a frame (a replay starts its time line on the first)."""

    def _take(self, timeout_s: float, newer_than: int, oldest: bool) -> Frame | None:
        self._on_request()
        if self._thread is None and not self._finished:
            raise DeviceIOError(f"{type(self).__name__}: the camera is not open")
        deadline = self.clock.now_ns() + s_to_ns(max(0.0, timeout_s))

        def ready() -> bool:
            f = self._frame
            return ((f is not None and f.seq > newer_than) or self._fatal is not None
                    or self._finished or self._stop.is_set())

        if self.clock.is_virtual:
            while True:
                with self._cond:
                    if ready():
                        break
                    due = self._due_ns
                now = self.clock.now_ns()
                if now >= deadline:
                    break
                if due is None:  # no frame announced: look again a little later
                    self.clock.sleep_until_ns(min(deadline, now + self.VIRTUAL_POLL_NS))
                elif due > now:  # asleep until the announced frame: wake with it
                    self.clock.sleep_until_ns(min(deadline, due))
                else:  # the frame due now is being made: no clock time passes meanwhile
                    with self._cond:
                        if not ready() and self._due_ns == due:
                            self._cond.wait(0.05)
        else:
            with self._cond:
                while not ready():
                    remaining = deadline - self.clock.now_ns()
                    if remaining <= 0:
                        break
                    self._cond.wait(remaining / 1e9)
        with self._cond:
            f = self._frame
            if oldest and f is not None and f.seq > newer_than:
                f = next(h for h in self._held if h.seq > newer_than)  # _frame is held last
            if f is None or f.seq <= newer_than:
                if self._fatal is not None:
                    err = self._fatal
                    if isinstance(err, YoubotlocError):
                        raise type(err)(str(err)) from err
                    raise DeviceIOError(f"camera capture stopped: {err}") from err
                return None
            self._taken = max(self._taken, f.seq)
            age = self.clock.now_ns() - f.t_ns if f.clock == self.clock.name else 0
            self._stats.last_age_ns = age
            self._cond.notify_all()
        return dataclasses.replace(f, meta={**f.meta, "age_ns": age})

    @property
    def stats(self) -> CaptureStats:
        """A snapshot of the counters."""
        with self._cond:
            return dataclasses.replace(self._stats)

    @property
    def finished(self) -> bool:
        """True once a finite source delivered its last frame and that frame was taken."""
        with self._cond:
            return self._finished and (self._frame is None or self._taken >= self._frame.seq)

    @property
    def waits_for_consumer(self) -> bool:
        """True for a lockstep producer (each frame waits until it was handed out)."""
        return self._lockstep

    def pop_events(self) -> list[CameraEvent]:
        """Events since the last call (disconnects, reconnects, stamp fallbacks, end)."""
        with self._cond:
            out = list(self._events)
            self._events.clear()
            return out

    # --- capture thread ----------------------------------------------------------------------
    def _event(self, kind: str, detail: str = "", gap_ns: int | None = None) -> None:
        ev = CameraEvent(self.clock.now_ns(), self.clock.name, kind, detail, gap_ns)
        with self._cond:
            self._events.append(ev)

    def _run(self) -> None:
        with participation(self.clock):
            self._joined.set()
            try:
                self._loop()
            except BaseException as err:  # handed to the consumer by latest()
                if not isinstance(err, YoubotlocError):
                    log.exception("%s: capture thread failed", type(self).__name__)
                else:
                    log.error("%s: %s", type(self).__name__, err)
                with self._cond:
                    self._fatal = err
                    self._stats.last_error = str(err)
                    self._stats.connected = False
            finally:
                with self._cond:
                    self._finished = True
                    self._due_ns = None
                    self._cond.notify_all()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                cap = self._capture()
            except DeviceIOError as err:
                if not self._reconnect or self._stop.is_set():
                    raise
                self._recover(err)
                continue
            if cap is None:
                if not self._stop.is_set():
                    self._event("end")
                return
            self._publish(cap)

    def _sleep_until(self, t_ns: int) -> bool:
        """Sleep on the clock until ``t_ns`` unless stopped; True when stopped."""
        return sleep_until_or_stop(self.clock, t_ns, self._stop)

    def _pace_until(self, t_ns: int) -> bool:
        """Announce that the next frame is captured at ``t_ns`` and sleep until then unless
        stopped; True when stopped. For ``_capture()`` hooks that make frames at known times:
        a virtual-time consumer in :meth:`latest` then sleeps exactly to ``t_ns``."""
        with self._cond:
            self._due_ns = t_ns
            self._cond.notify_all()
        return self._sleep_until(t_ns)

    def _sleep_s(self, seconds: float) -> bool:
        """Sleep on the clock unless stopped; True when stopped."""
        return self._sleep_until(self.clock.now_ns() + s_to_ns(seconds))

    def _recover(self, err: BaseException) -> None:
        lost_at = self._last_t_ns if self._last_t_ns is not None else self.clock.now_ns()
        with self._cond:
            self._stats.connected = False
            self._stats.last_error = str(err)
        log.warning("%s: lost the camera (%s); reconnecting", type(self).__name__, err)
        self._event("disconnected", str(err))
        with self._cond:
            self._due_ns = None
        self._disconnect_quietly()
        delay, max_delay, factor = self._backoff
        attempts = 0
        last_msg = ""
        while not self._stop.is_set():
            if self._sleep_s(delay):
                return
            attempts += 1
            try:
                self._connect()
            except YoubotlocError as e:
                msg = str(e)
                with self._cond:
                    self._stats.last_error = msg
                if msg != last_msg:
                    log.info("%s: reconnect attempt %d failed: %s", type(self).__name__,
                             attempts, msg)
                    self._event("reconnect_failed", msg, self.clock.now_ns() - lost_at)
                    last_msg = msg
                delay = min(max_delay, delay * factor)
                continue
            with self._cond:
                self._stats.reconnects += 1
                self._stats.connected = True
                self._stats.last_error = ""
            self._gap_from_ns = lost_at
            self._last_t_ns = None
            log.warning("%s: camera back after %d attempt(s)", type(self).__name__, attempts)
            self._event("reconnected", f"after {attempts} attempt(s)",
                        self.clock.now_ns() - lost_at)
            return

    def _publish(self, cap: Captured) -> None:
        if cap.duplicate:
            with self._cond:
                self._stats.duplicate += 1
            return
        meta = dict(cap.meta)
        gap = None
        if self._gap_from_ns is not None:
            gap = max(0, cap.t_ns - self._gap_from_ns)
            meta["gap_before_ns"] = gap
            self._gap_from_ns = None
        self._last_t_ns = cap.t_ns
        if self._lockstep:
            self._wait_taken()
        with self._cond:
            if self._stop.is_set() and self._lockstep:
                return
            self._seq += 1
            held = self._held
            if len(held) == held.maxlen and held[0].seq > self._taken:
                self._stats.skipped += 1  # the oldest held frame leaves, never taken
            self._frame = Frame(t_ns=cap.t_ns, clock=self._frame_clock(), seq=self._seq,
                                image=cap.image, stamp_source=cap.stamp_source, right=cap.right,
                                dropped_before=cap.dropped_before, meta=meta)
            held.append(self._frame)
            self._stats.new += 1
            self._stats.dropped += cap.dropped_before
            if cap.stamp_source == "v4l2_buffer":
                self._stats.stamps_v4l2 += 1
            elif cap.stamp_source == "dequeue":
                self._stats.stamps_dequeue += 1
            if gap is not None:
                self._stats.gaps += 1
                self._stats.gap_ns_total += gap
            self._cond.notify_all()

    def _frame_clock(self) -> str:
        return self.clock.name

    def _wait_taken(self) -> None:
        """Block the producer until the current frame was handed out (lockstep)."""
        def taken() -> bool:
            return (self._frame is None or self._taken >= self._frame.seq
                    or self._stop.is_set())
        if self.clock.is_virtual:
            while True:
                with self._cond:
                    if taken():
                        return
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS // 2)
        with self._cond:
            while not taken():
                self._cond.wait(0.1)
