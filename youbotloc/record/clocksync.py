"""The recorder's link to the remote clock: measure it, log every measurement, correct stamps.

During a recording :class:`ClockLink` runs an SNTP burst (``youbotloc.timesync``) every
``timesync.interval_s`` and appends each measurement to ``clock.jsonl`` (timesync's clock-log
line, :func:`youbotloc.timesync.model.write_measurement`). The live correction (``t_local_ns`` in
``base.csv``/``joints.csv``) uses a fit of the last 30 measurements; ``dataset build`` refits
all of them with :func:`fit_clock_model`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from youbotloc.clock import Clock
from youbotloc.config import Config
from youbotloc.errors import SessionError, TimeSyncError, YoubotlocError
from youbotloc.registry import DeviceContext
from youbotloc.timesync.client import Measurement, make_client
from youbotloc.timesync.errors import KissOfDeathError
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.model import read_measurements as _read
from youbotloc.timesync.model import write_measurement as _write
from youbotloc.timesync.monitor import BurstClient, SyncMonitor
from youbotloc.writers import DiskFullError

log = logging.getLogger(__name__)


class LocalModel(Protocol):
    def to_local_array(self, t_remote_ns: np.ndarray) -> np.ndarray: ...


def fit_clock_model(ms: Sequence[Any]) -> LocalModel:
    """Refit the whole log with :meth:`youbotloc.timesync.model.ClockModel.fit` (robust
    offset + drift)."""
    return ClockModel.fit(list(ms))


def write_measurement(f: Any, m: Any) -> None:
    """Append one measurement to ``clock.jsonl`` (timesync's clock-log line format)."""
    _write(f, m)


def read_measurements(path: str | Path) -> list[Any]:
    """The measurements in a ``clock.jsonl`` (a torn last line is skipped)."""
    try:
        return _read(path)
    except TimeSyncError as err:
        raise SessionError(f"{path}: {err}") from err


class ClockLink:
    """The recorder's side of :class:`~youbotloc.timesync.monitor.SyncMonitor`, which does the
    measuring (schedule, bursts, failures, kiss-o'-death, the live fit). This adds only what a
    recording needs: each measurement appended to ``clock.jsonl``, failures and a
    kiss-o'-death noted as ``timesync`` events, a full disk handed to the recorder, one
    measurement before the threads start and one after they stop (to bracket the recording),
    and the live correction of remote stamps with a fit of the last
    :attr:`LIVE_FIT_MEASUREMENTS` measurements.

    Args:
        client: an object with ``burst(n) -> Measurement`` (``SntpClient``), or ``None`` when
            remote stamps are on the host clock already (``timesync.remote: none``).
        clock: the host clock the thread waits on.
        interval_s: seconds between bursts.
        burst: exchanges per burst.
        outlier_sigma: the live fit's outlier gate (``timesync.outlier_sigma``).
    """

    #: the live correction fits this many latest measurements; ``dataset build`` refits all
    LIVE_FIT_MEASUREMENTS = 30

    def __init__(self, client: BurstClient | None, clock: Clock, interval_s: float = 2.0,
                 burst: int = 4, *, outlier_sigma: float = 3.0) -> None:
        self.client = client
        self.clock = clock
        self.interval_s = interval_s
        self.burst = burst
        self.monitor: SyncMonitor | None = None if client is None else SyncMonitor(
            client, clock, interval_s, burst, on_measurement=self._log, on_error=self._failed,
            outlier_sigma=outlier_sigma, max_kept=None, fit_last=self.LIVE_FIT_MEASUREMENTS)
        self._sink: Any = None
        self._event: Callable[..., None] = lambda kind, msg, **kw: None
        self._on_full: Callable[[], None] | None = None

    @classmethod
    def from_config(cls, cfg: Config, ctx: DeviceContext) -> ClockLink:
        """The link ``cfg.timesync`` asks for (``none``: stamps need no correction)."""
        client = make_client(cfg.timesync, ctx)
        return cls(client, ctx.clock, cfg.timesync.interval_s, cfg.timesync.burst,
                   outlier_sigma=cfg.timesync.outlier_sigma)

    def attach(self, sink: Any, event: Callable[..., None],
               on_disk_full: Callable[[], None] | None = None) -> None:
        """Where measurements go (a :class:`JsonlAppender`), how events are noted, and what
        to do when the disk is full."""
        self._sink = sink
        self._event = event
        self._on_full = on_disk_full

    # -- what the monitor measured -----------------------------------------------------------
    @property
    def measurements(self) -> list[Measurement]:
        """Every measurement so far."""
        return [] if self.monitor is None else list(self.monitor.measurements)

    @property
    def kiss_of_death(self) -> str | None:
        """The kiss-o'-death code that stopped the measurements, or ``None``."""
        return None if self.monitor is None else self.monitor.kiss_of_death

    @property
    def failures(self) -> int:
        """Failed bursts (a kiss-o'-death not counted)."""
        return 0 if self.monitor is None else self.monitor.errors

    @property
    def identity(self) -> bool:
        """True when no correction is needed (no remote clock)."""
        return self.client is None

    @property
    def offset_ms(self) -> float | None:
        """Latest measured remote-minus-local offset (ms); ``None`` before a measurement."""
        if self.monitor is None:
            return 0.0
        m = self.monitor.latest
        return None if m is None else int(m.remote_minus_mono_ns) / 1e6

    def to_local(self, t_remote_ns: int) -> int:
        """A remote stamp on the host clock with the model so far; -1 before a measurement."""
        if self.monitor is None:
            return t_remote_ns
        model = self.monitor.model
        return -1 if model is None else model.to_local(t_remote_ns)

    # -- the recorder's additions ------------------------------------------------------------
    def _log(self, m: Measurement) -> None:
        if self._sink is None:
            return
        try:
            write_measurement(self._sink.text_writer(), m)
        except DiskFullError:
            if self._on_full is not None:
                self._on_full()

    def _failed(self, err: Exception) -> None:
        if isinstance(err, KissOfDeathError):
            self._event("timesync", f"clock measurement stopped: {err}; the session keeps the "
                        f"{len(self.measurements)} measurements taken before it")
        elif isinstance(err, YoubotlocError):
            n = self.failures
            if n in (1, 5) or n % 50 == 0:
                self._event("timesync", f"clock measurement failed ({n}x): {err}")
        else:
            self._event("error", f"clock link stopped: {err}")

    def measure_once(self) -> None:
        """One burst now (nothing after a kiss-o'-death)."""
        if self.monitor is not None:
            self.monitor.measure_once()

    def start(self) -> None:
        """Measure once now (so the first samples can be corrected), then on a thread."""
        if self.monitor is None:
            return
        self.monitor.measure_once()
        if self.monitor.kiss_of_death is None:
            self.monitor.start()

    def halt(self) -> None:
        """No burst after this one until :meth:`stop` (called as the recording stops: once
        the recorder leaves virtual time, time jumps, and the thread must not measure at
        every jump while the other threads wind down)."""
        if self.monitor is not None:
            self.monitor.request_stop()

    def stop(self) -> None:
        """Stop measuring (one last measurement after the thread ended, to bracket the
        recording)."""
        if self.monitor is None or not self.monitor.started:
            return
        self.monitor.stop(timeout_s=5.0)
        self.monitor.measure_once()
