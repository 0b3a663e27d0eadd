"""The one clock measurer: a thread that measures the remote clock periodically and keeps a live
clock model. The recorder uses it through :class:`youbotloc.record.clocksync.ClockLink`, which
adds only what a recording needs (``clock.jsonl``, events, the live stamp correction)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Protocol

from youbotloc.clock import Clock, participation, s_to_ns, sleep_until_or_stop
from youbotloc.errors import TimeSyncError, YoubotlocError
from youbotloc.timesync.client import Measurement
from youbotloc.timesync.errors import KissOfDeathError
from youbotloc.timesync.model import ClockModel

log = logging.getLogger(__name__)


class BurstClient(Protocol):
    """What the monitor measures with: :class:`~youbotloc.timesync.client.SntpClient`, or a
    test's fake."""

    def burst(self, n: int = 4) -> Measurement: ...


class SyncMonitor:
    """Measures every ``interval_s`` (a burst of ``burst`` exchanges, the best kept), calls
    ``on_measurement`` with each, and refits :attr:`model`.

    A kiss-o'-death (RFC 5905 7.4: ``RATE`` slow down, ``DENY``/``RSTR`` go away) stops the
    measurements for good: :attr:`kiss_of_death` holds its code, the thread ends, and
    :meth:`measure_once` sends nothing more. The measurements taken before it are kept. Any other
    failed burst is counted in :attr:`errors` and the next one is tried on schedule.

    In virtual time (``clock.is_virtual``) the thread takes part in time advancement
    (``clock.participant()``): the simulation does not run ahead of its measurements. Call
    :meth:`stop` from a thread that is not holding virtual time still (not a participant, or
    one whose other participants keep sleeping), or the monitor cannot reach its next wake-up.

    Args:
        client: the SNTP client (anything with ``burst(n) -> Measurement``).
        clock: the clock the interval is measured on (the host clock, ``ctx.clock``).
        interval_s: time between bursts.
        burst: exchanges per burst.
        on_measurement: called with each measurement (the recorder appends it to
            ``clock.jsonl``); exceptions are logged, not raised.
        outlier_sigma: passed to :meth:`ClockModel.fit`.
        on_error: called with each failed burst's error, the kiss-o'-death included, and with
            the error that ended the thread if one did.
        max_kept: at most this many latest measurements are kept (``None``: all).
        fit_last: the live model is fitted over this many latest measurements (``None``: all
            kept).
    """

    def __init__(self, client: BurstClient, clock: Clock, interval_s: float = 2.0,
                 burst: int = 4, on_measurement: Callable[[Measurement], None] | None = None, *,
                 outlier_sigma: float = 3.0,
                 on_error: Callable[[Exception], None] | None = None,
                 max_kept: int | None = 600, fit_last: int | None = None) -> None:
        if interval_s <= 0:
            raise ValueError("interval_s must be positive")
        self.client = client
        self.clock = clock
        self.interval_ns = s_to_ns(interval_s)
        self.burst = int(burst)
        self.on_measurement = on_measurement
        self.on_error = on_error
        self.outlier_sigma = outlier_sigma
        self.max_kept = max_kept
        self.fit_last = fit_last
        self.measurements: list[Measurement] = []
        self.errors = 0
        self.last_error: Exception | None = None
        #: the kiss-o'-death code that stopped the measurements, or None
        self.kiss_of_death: str | None = None
        self._model: ClockModel | None = None
        self._latest: Measurement | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._first = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def model(self) -> ClockModel | None:
        """The current live estimate (``None`` before the first successful measurement)."""
        with self._lock:
            return self._model

    @property
    def latest(self) -> Measurement | None:
        """The last successful measurement (``None`` before the first)."""
        with self._lock:
            return self._latest

    @property
    def started(self) -> bool:
        """True once :meth:`start` ran."""
        return self._thread is not None

    def wait_first(self, timeout_s: float | None = None) -> bool:
        """Block (wall time) until the thread's first burst finished, successfully or not."""
        return self._first.wait(timeout_s)

    def start(self) -> SyncMonitor:
        """Start the thread (once)."""
        if self._thread is not None:
            raise RuntimeError("SyncMonitor already started")
        self._thread = threading.Thread(target=self._run, name="timesync-monitor", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Let the thread end at its next wake-up without another burst (no join)."""
        self._stop.set()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop and join the thread (within ``timeout_s`` of wall time)."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)
            if t.is_alive():
                log.warning("time-sync monitor did not stop within %.1f s", timeout_s)

    def __enter__(self) -> SyncMonitor:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _failed(self, err: Exception) -> None:
        self.last_error = err
        if self.on_error is not None:
            try:
                self.on_error(err)
            except Exception:  # a bad callback must not end the monitor
                log.exception("on_error callback failed")

    def measure_once(self) -> Measurement | None:
        """One burst, recorded and fitted; ``None`` when it failed (counted in :attr:`errors`),
        after a kiss-o'-death (which also stops the thread), and ever after one (nothing is
        sent)."""
        if self.kiss_of_death is not None:
            return None
        try:
            m = self.client.burst(self.burst)
        except KissOfDeathError as err:
            self.kiss_of_death = err.code
            self._stop.set()
            log.warning("%s; clock measurements stop (%d kept)", err, len(self.measurements))
            self._failed(err)
            return None
        except YoubotlocError as err:
            self.errors += 1
            log.debug("clock measurement failed: %s", err)
            self._failed(err)
            return None
        with self._lock:
            self.measurements.append(m)
            if self.max_kept is not None and len(self.measurements) > self.max_kept:
                del self.measurements[: len(self.measurements) - self.max_kept]
            self._latest = m
            recent = (self.measurements if self.fit_last is None
                      else self.measurements[-self.fit_last:])
            try:
                self._model = ClockModel.fit(recent, self.outlier_sigma)
            except TimeSyncError as err:  # keep the last good model
                log.debug("live clock fit failed: %s", err)
        if self.on_measurement is not None:
            try:
                self.on_measurement(m)
            except Exception:  # a bad callback must not end the monitor
                log.exception("on_measurement callback failed")
        return m

    def _run(self) -> None:
        try:
            with participation(self.clock):
                self._loop()
        except Exception as err:  # a client that raises something unexpected
            log.warning("time-sync monitor stopped: %s", err)
            self._failed(err)
        finally:
            self._first.set()

    def _loop(self) -> None:
        next_t = self.clock.now_ns()
        while not self._stop.is_set():
            self.measure_once()
            self._first.set()
            if self.kiss_of_death is not None:
                return
            next_t += self.interval_ns
            now = self.clock.now_ns()
            if next_t < now:
                next_t = now
            sleep_until_or_stop(self.clock, next_t, self._stop)
