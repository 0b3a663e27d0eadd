"""A thread that measures the remote clock periodically and keeps a live clock model."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from youbotloc.clock import Clock, participation, s_to_ns, sleep_until_or_stop
from youbotloc.errors import TimeSyncError
from youbotloc.timesync.client import Measurement, SntpClient
from youbotloc.timesync.errors import KissOfDeathError
from youbotloc.timesync.model import ClockModel

log = logging.getLogger(__name__)


class SyncMonitor:
    """Measures every ``interval_s`` (a burst of ``burst`` exchanges, the best kept), calls
    ``on_measurement`` with each, and refits :attr:`model`.

    In virtual time (``clock.is_virtual``) the thread takes part in time advancement
    (``clock.participant()``): the simulation does not run ahead of its measurements. Call
    :meth:`stop` from a thread that is not holding virtual time still (not a participant, or
    one whose other participants keep sleeping), or the monitor cannot reach its next wake-up.

    Args:
        client: the SNTP client.
        clock: the clock the interval is measured on (the host clock, ``ctx.clock``).
        interval_s: time between bursts.
        burst: exchanges per burst.
        on_measurement: called in the monitor thread with each measurement (the recorder
            appends it to ``clock.jsonl``); exceptions are logged, not raised.
        outlier_sigma: passed to :meth:`ClockModel.fit`.
        on_error: called with each failed burst's error.
        max_kept: the live model is fitted over at most this many latest measurements.
    """

    def __init__(self, client: SntpClient, clock: Clock, interval_s: float = 2.0, burst: int = 4,
                 on_measurement: Callable[[Measurement], None] | None = None, *,
                 outlier_sigma: float = 3.0,
                 on_error: Callable[[TimeSyncError], None] | None = None,
                 max_kept: int = 600) -> None:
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
        self.measurements: list[Measurement] = []
        self.errors = 0
        self.last_error: TimeSyncError | None = None
        self._model: ClockModel | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._first = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def model(self) -> ClockModel | None:
        """The current live estimate (``None`` before the first successful measurement)."""
        with self._lock:
            return self._model

    def wait_first(self, timeout_s: float | None = None) -> bool:
        """Block (wall time) until the first burst finished, successfully or not."""
        return self._first.wait(timeout_s)

    def start(self) -> SyncMonitor:
        """Start the thread (once)."""
        if self._thread is not None:
            raise RuntimeError("SyncMonitor already started")
        self._thread = threading.Thread(target=self._run, name="timesync-monitor", daemon=True)
        self._thread.start()
        return self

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

    def measure_once(self) -> Measurement | None:
        """One burst, recorded and fitted; ``None`` when it failed (counted in :attr:`errors`).

        Raises:
            KissOfDeathError: the server asked us to stop (also stops the thread).
        """
        try:
            m = self.client.burst(self.burst)
        except KissOfDeathError:
            raise
        except TimeSyncError as err:
            self.errors += 1
            self.last_error = err
            log.warning("clock measurement failed: %s", err)
            if self.on_error is not None:
                self.on_error(err)
            return None
        with self._lock:
            self.measurements.append(m)
            if len(self.measurements) > self.max_kept:
                del self.measurements[: len(self.measurements) - self.max_kept]
            self._model = ClockModel.fit(self.measurements, self.outlier_sigma)
        if self.on_measurement is not None:
            try:
                self.on_measurement(m)
            except Exception:  # a bad callback must not end the monitor
                log.exception("on_measurement callback failed")
        return m

    def _run(self) -> None:
        with participation(self.clock):
            self._loop()

    def _loop(self) -> None:
        next_t = self.clock.now_ns()
        while not self._stop.is_set():
            try:
                self.measure_once()
            except KissOfDeathError as err:
                self.last_error = err
                log.error("%s; clock measurements stop", err)
                if self.on_error is not None:
                    self.on_error(err)
                self._first.set()
                return
            self._first.set()
            next_t += self.interval_ns
            now = self.clock.now_ns()
            if next_t < now:
                next_t = now
            sleep_until_or_stop(self.clock, next_t, self._stop)
