"""The recorder's link to the remote clock: measure it, log every measurement, correct stamps.

During a recording :class:`ClockLink` runs an SNTP burst (``youbotloc.timesync``) every
``timesync.interval_s`` and appends each measurement to ``clock.jsonl`` as one JSON object
(:meth:`youbotloc.timesync.client.Measurement.to_dict`). The live correction (``t_local_ns`` in
``base.csv``/``joints.csv``) uses a fit of the measurements so far; ``dataset build`` refits
all of them with :func:`fit_clock_model`.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from youbotloc.clock import Clock
from youbotloc.config import Config
from youbotloc.errors import SessionError, TimeSyncError, YoubotlocError
from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)


class LocalModel(Protocol):
    def to_local_array(self, t_remote_ns: np.ndarray) -> np.ndarray: ...


class LinearClockModel:
    """``remote - host_mono = a + b (t_mono - t0)``, fitted by least squares (weighted towards
    the exchanges with the shortest round trip); a single measurement gives a pure offset.

    Used when :mod:`youbotloc.timesync.model` is not available.
    """

    def __init__(self, a_ns: float, b: float, t0_ns: int) -> None:
        self.a_ns = float(a_ns)
        self.b = float(b)
        self.t0_ns = int(t0_ns)

    @classmethod
    def fit(cls, ms: Sequence[Any]) -> LinearClockModel:
        if not ms:
            raise TimeSyncError("no clock measurements to fit")
        t = np.array([m.t_mono_ns for m in ms], dtype=np.float64)
        y = np.array([m.remote_minus_mono_ns for m in ms], dtype=np.float64)
        d = np.array([max(m.delay_ns, 1) for m in ms], dtype=np.float64)
        t0 = int(t[0])
        if len(ms) == 1 or np.ptp(t) < 1e6:
            w = 1.0 / d
            return cls(float(np.sum(w * y) / np.sum(w)), 0.0, t0)
        # reject outliers against the median, then weighted linear fit
        med = np.median(y)
        mad = np.median(np.abs(y - med)) * 1.4826 + 1e3
        keep = np.abs(y - med) < 6 * mad + 0.5 * np.ptp(y)
        x = (t[keep] - t0) / 1e9
        w = 1.0 / d[keep]
        A = np.stack([np.ones_like(x), x], axis=1) * np.sqrt(w)[:, None]
        sol, *_ = np.linalg.lstsq(A, y[keep] * np.sqrt(w), rcond=None)
        return cls(float(sol[0]), float(sol[1]) / 1e9, t0)

    def offset_ns(self, t_mono_ns: float) -> float:
        return self.a_ns + self.b * (t_mono_ns - self.t0_ns)

    def to_local(self, t_remote_ns: int) -> int:
        return int(round((t_remote_ns - self.a_ns + self.b * self.t0_ns) / (1.0 + self.b)))

    def to_local_array(self, t_remote_ns: np.ndarray) -> np.ndarray:
        t = np.asarray(t_remote_ns, dtype=np.float64)
        return np.round((t - self.a_ns + self.b * self.t0_ns) / (1.0 + self.b)).astype(np.int64)


def fit_clock_model(ms: Sequence[Any]) -> LocalModel:
    """The timesync helper's ``ClockModel.fit`` when present, else :class:`LinearClockModel`."""
    try:
        from youbotloc.timesync.model import ClockModel  # type: ignore[import-not-found]
    except ImportError:
        return LinearClockModel.fit(ms)
    return ClockModel.fit(list(ms))  # type: ignore[no-any-return]


def write_measurement(f: Any, m: Any) -> None:
    """Append one measurement as a JSON line to the text file ``f``."""
    f.write(json.dumps(m.to_dict(), sort_keys=True, separators=(",", ":")) + "\n")


def read_measurements(path: str | Path) -> list[Any]:
    """The measurements in a ``clock.jsonl``, tolerating a torn last line."""
    from youbotloc.record.session import read_jsonl
    from youbotloc.timesync.client import Measurement
    out = []
    for i, obj in enumerate(read_jsonl(Path(path))):
        try:
            out.append(Measurement.from_dict(obj))
        except TimeSyncError as err:
            raise SessionError(f"{path}: measurement {i + 1}: {err}") from err
    return out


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
        self._model: LinearClockModel | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sink: Any = None
        self._event: Callable[..., None] = lambda kind, msg, **kw: None
        self.failures = 0

    @classmethod
    def from_config(cls, cfg: Config, ctx: DeviceContext) -> ClockLink:
        """The link ``cfg.timesync`` asks for (``none``: stamps need no correction)."""
        from youbotloc.timesync.client import make_client
        client = make_client(cfg.timesync, ctx)
        return cls(client, ctx.clock, cfg.timesync.interval_s, cfg.timesync.burst)

    def attach(self, sink: Any, event: Callable[..., None]) -> None:
        """Where measurements go (a :class:`JsonlAppender`) and how events are noted."""
        self._sink = sink
        self._event = event

    @property
    def identity(self) -> bool:
        """True when no correction is needed (no remote clock)."""
        return self.client is None

    @property
    def offset_ms(self) -> float | None:
        """Latest fitted remote-minus-local offset (ms); ``None`` before a measurement."""
        with self._lock:
            if self._model is None:
                return 0.0 if self.client is None else None
            return self._model.offset_ns(self.clock.now_ns()) / 1e6

    def to_local(self, t_remote_ns: int) -> int:
        """A remote stamp on the host clock with the model so far; -1 before a measurement."""
        if self.client is None:
            return t_remote_ns
        with self._lock:
            return -1 if self._model is None else self._model.to_local(t_remote_ns)

    def measure_once(self) -> None:
        try:
            m = self.client.burst(self.burst)
        except YoubotlocError as err:
            self.failures += 1
            if self.failures in (1, 5) or self.failures % 50 == 0:
                self._event("timesync", f"clock measurement failed ({self.failures}x): {err}")
            return
        if self._sink is not None:
            write_measurement(self._sink.text_writer(), m)
        with self._lock:
            self.measurements.append(m)
            recent = self.measurements[-30:]
            self._model = LinearClockModel.fit(recent)

    def _loop(self) -> None:
        ctx = self.clock.participant() if self.clock.is_virtual else None
        if ctx is not None:
            ctx.__enter__()
        try:
            while not self._stop.is_set():
                self.measure_once()
                end = self.clock.now_ns() + int(self.interval_s * 1e9)
                while not self._stop.is_set() and self.clock.now_ns() < end:
                    if self.clock.is_virtual:
                        self.clock.sleep_until_ns(min(end, self.clock.now_ns() + 200_000_000))
                    else:
                        self._stop.wait(min(0.2, (end - self.clock.now_ns()) / 1e9))
        except Exception as err:
            log.warning("clock link stopped: %s", err)
            self._event("error", f"clock link stopped: {err}")
        finally:
            if ctx is not None:
                ctx.__exit__(None, None, None)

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
