"""The recorder's link to the remote clock: measure it, log every measurement, correct stamps.

During a recording :class:`ClockLink` runs an SNTP burst (``youbotloc.timesync``) every
``timesync.interval_s`` and appends each measurement to ``clock.jsonl`` (timesync's clock-log
line, :func:`youbotloc.timesync.model.write_measurement`). The live correction (``t_local_ns`` in
``base.csv``/``joints.csv``) uses a fit of the last 30 measurements; ``dataset build`` refits
all of them with :func:`fit_clock_model`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from youbotloc.clock import Clock, participation, sleep_until_or_stop
from youbotloc.config import Config
from youbotloc.errors import SessionError, TimeSyncError, YoubotlocError
from youbotloc.record.writers import DiskFullError
from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)


class LocalModel(Protocol):
    def to_local_array(self, t_remote_ns: np.ndarray) -> np.ndarray: ...


def fit_clock_model(ms: Sequence[Any]) -> LocalModel:
    """Refit the whole log with :meth:`youbotloc.timesync.model.ClockModel.fit` (robust
    offset + drift)."""
    from youbotloc.timesync.model import ClockModel
    return ClockModel.fit(list(ms))


def write_measurement(f: Any, m: Any) -> None:
    """Append one measurement to ``clock.jsonl`` (timesync's clock-log line format)."""
    from youbotloc.timesync.model import write_measurement as _write
    _write(f, m)


def read_measurements(path: str | Path) -> list[Any]:
    """The measurements in a ``clock.jsonl`` (a torn last line is skipped)."""
    from youbotloc.timesync.model import read_measurements as _read
    try:
        return _read(path)
    except TimeSyncError as err:
        raise SessionError(f"{path}: {err}") from err


class ClockLink:
    """Measures the remote clock on a thread while recording.

    Args:
        client: an object with ``burst(n) -> Measurement`` (``SntpClient``), or ``None`` when
            remote stamps are on the host clock already (``timesync.remote: none``).
        clock: the host clock the thread waits on.
        interval_s: seconds between bursts.
        burst: exchanges per burst.
    """

    def __init__(self, client: Any, clock: Clock, interval_s: float = 2.0,
                 burst: int = 4) -> None:
        self.client = client
        self.clock = clock
        self.interval_s = interval_s
        self.burst = burst
        self.measurements: list[Any] = []
        self._model: Any = None
        self._last_offset_ns: int | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        #: the kiss-o'-death code that stopped the measurements, or None
        self.kiss_of_death: str | None = None
        self._thread: threading.Thread | None = None
        self._sink: Any = None
        self._event: Callable[..., None] = lambda kind, msg, **kw: None
        self._on_full: Callable[[], None] | None = None
        self.failures = 0

    @classmethod
    def from_config(cls, cfg: Config, ctx: DeviceContext) -> ClockLink:
        """The link ``cfg.timesync`` asks for (``none``: stamps need no correction)."""
        from youbotloc.timesync.client import make_client
        client = make_client(cfg.timesync, ctx)
        return cls(client, ctx.clock, cfg.timesync.interval_s, cfg.timesync.burst)

    def attach(self, sink: Any, event: Callable[..., None],
               on_disk_full: Callable[[], None] | None = None) -> None:
        """Where measurements go (a :class:`JsonlAppender`), how events are noted, and what
        to do when the disk is full."""
        self._sink = sink
        self._event = event
        self._on_full = on_disk_full

    @property
    def identity(self) -> bool:
        """True when no correction is needed (no remote clock)."""
        return self.client is None

    @property
    def offset_ms(self) -> float | None:
        """Latest fitted remote-minus-local offset (ms); ``None`` before a measurement."""
        with self._lock:
            if self._last_offset_ns is None:
                return 0.0 if self.client is None else None
            return self._last_offset_ns / 1e6

    def to_local(self, t_remote_ns: int) -> int:
        """A remote stamp on the host clock with the model so far; -1 before a measurement."""
        if self.client is None:
            return t_remote_ns
        with self._lock:
            return -1 if self._model is None else self._model.to_local(t_remote_ns)

    def measure_once(self) -> None:
        if self.kiss_of_death is not None:
            return
        from youbotloc.timesync.errors import KissOfDeathError
        try:
            m = self.client.burst(self.burst)
        except KissOfDeathError as err:
            # RFC 5905 7.4: a kiss-o'-death means stop sending to this server (RATE: slow
            # down; DENY/RSTR: go away). Keep the offsets measured so far and stop polling.
            self.kiss_of_death = err.code
            self._stop.set()
            log.warning("clock measurement stopped: %s", err)
            self._event("timesync", f"clock measurement stopped: {err}; the session keeps the "
                        f"{len(self.measurements)} measurements taken before it")
            return
        except YoubotlocError as err:
            self.failures += 1
            if self.failures in (1, 5) or self.failures % 50 == 0:
                self._event("timesync", f"clock measurement failed ({self.failures}x): {err}")
            return
        if self._sink is not None:
            try:
                write_measurement(self._sink.text_writer(), m)
            except DiskFullError:
                if self._on_full is not None:
                    self._on_full()
                return
        with self._lock:
            self.measurements.append(m)
            recent = self.measurements[-30:]
            self._last_offset_ns = int(m.remote_minus_mono_ns)
            try:
                self._model = fit_clock_model(recent)
            except TimeSyncError as err:
                log.debug("live clock fit failed: %s", err)

    def _loop(self) -> None:
        try:
            with participation(self.clock):
                while not self._stop.is_set():
                    self.measure_once()
                    end = self.clock.now_ns() + int(self.interval_s * 1e9)
                    while not self._stop.is_set() and self.clock.now_ns() < end:
                        # wake at least every 200 ms of clock time to look at the stop flag
                        wake = min(end, self.clock.now_ns() + 200_000_000)
                        sleep_until_or_stop(self.clock, wake, self._stop)
        except Exception as err:
            log.warning("clock link stopped: %s", err)
            self._event("error", f"clock link stopped: {err}")

    def start(self) -> None:
        """Measure once now (so the first samples can be corrected), then on a thread."""
        if self.client is None:
            return
        self.measure_once()
        self._thread = threading.Thread(target=self._loop, name="rec-clock", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop measuring (one last measurement first, to bracket the recording)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
            self.measure_once()
