"""The clock model of a session: offset and drift of the remote clock against ``host_mono``.

Each :class:`~youbotloc.timesync.client.Measurement` gives ``remote - host_mono`` at one local
monotonic time. :meth:`ClockModel.fit` fits a line to those points robustly (packets delayed in
a queue give round trips far above the rest and offsets off by up to half the extra delay; they
are rejected by round trip and then by residual), and converts remote stamps to ``host_mono``:

    remote = mono + offset_ns + drift * (mono - ref_mono_ns)
    mono   = ref_mono_ns + (remote - offset_ns - ref_mono_ns) / (1 + drift)

A remote clock that is ahead (positive offset) gives corrected stamps that are *earlier* than
the raw remote stamps.

Every measurement of a recording is stored as one JSON line (``clock.jsonl``, see
:func:`write_measurement` / :func:`read_measurements`), so the fit can be redone offline.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO, Any

import numpy as np

from youbotloc.errors import TimeSyncError
from youbotloc.files import read_log
from youbotloc.timesync.client import Measurement

log = logging.getLogger(__name__)

CLOCK_LOG_VERSION = 1
_MAD_TO_SIGMA = 1.4826


def _robust_start(xs: np.ndarray, ys: np.ndarray, *, fit_slope: bool) -> tuple[float, float]:
    """The fit's robust start ``(intercept, slope)``: the median of the slopes between points
    half the set apart (0 when ``fit_slope`` is false), then the median intercept."""
    b = 0.0
    if fit_slope:
        h = max(1, xs.size // 2)
        dx = xs[h:] - xs[:-h]
        ok = dx > 0
        if ok.any():
            b = float(np.median((ys[h:] - ys[:-h])[ok] / dx[ok]))
    return float(np.median(ys - b * xs)), b


def _robust_sigma(r: np.ndarray, floor: float) -> float:
    if r.size == 0:
        return floor
    return max(_MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r)))), floor)


@dataclass(frozen=True)
class ClockModel:
    """A fitted (or identity) mapping from the remote clock to ``host_mono``.

    Attributes:
        offset_ns: remote minus ``host_mono`` at ``ref_mono_ns``.
        drift: d(remote - mono)/d(mono), dimensionless (``drift_ppm`` = drift * 1e6; positive:
            the remote clock runs fast).
        ref_mono_ns: the ``host_mono`` time the offset refers to (median of the measurements).
        uncertainty_ns: 1-sigma statistical error of a corrected stamp at ``ref_mono_ns`` (the
            fit's standard error; see :meth:`uncertainty_at` elsewhere). It assumes the network
            path is symmetric on average, which NTP cannot check.
        asymmetry_bound_ns: half the smallest round trip used: the worst-case extra error if the
            path were entirely one-sided.
        residual_sigma_ns: robust scatter of the used measurements about the fit.
        drift_sigma: standard error of ``drift``.
        n_used: measurements used in the fit.
        n_total: measurements given.
        ntp_offset_ns: mean remote-minus-local-*realtime* offset of the used measurements (what
            NTP tools print).
        t_first_mono_ns, t_last_mono_ns: the window the measurements cover.
        min_delay_ns: the smallest round trip used.
    """

    offset_ns: int = 0
    drift: float = 0.0
    ref_mono_ns: int = 0
    uncertainty_ns: float = 0.0
    residual_sigma_ns: float = 0.0
    drift_sigma: float = 0.0
    n_used: int = 0
    n_total: int = 0
    ntp_offset_ns: int = 0
    t_first_mono_ns: int = 0
    t_last_mono_ns: int = 0
    min_delay_ns: int = 0
    asymmetry_bound_ns: int = 0

    @property
    def drift_ppm(self) -> float:
        """Drift in parts per million (positive: the remote clock runs fast)."""
        return self.drift * 1e6

    @property
    def is_identity(self) -> bool:
        """True when no correction is applied."""
        return self.offset_ns == 0 and self.drift == 0.0

    @classmethod
    def identity(cls) -> ClockModel:
        """No correction (``timesync.remote: none``: remote stamps are on the host clock)."""
        return cls()

    # -- conversion -------------------------------------------------------------------------

    def to_local(self, t_remote_ns: int) -> int:
        """A remote-clock stamp to ``host_mono`` ns."""
        d = int(t_remote_ns) - self.offset_ns - self.ref_mono_ns
        if self.drift == 0.0:
            return self.ref_mono_ns + d
        return self.ref_mono_ns + int(round(d / (1.0 + self.drift)))

    def to_local_array(self, t_remote_ns: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`to_local` (int64 in, int64 out)."""
        t = np.asarray(t_remote_ns, dtype=np.int64)
        d = t - np.int64(self.offset_ns + self.ref_mono_ns)
        if self.drift == 0.0:
            return d + np.int64(self.ref_mono_ns)
        return np.rint(d.astype(np.float64) / (1.0 + self.drift)).astype(np.int64) + np.int64(
            self.ref_mono_ns)

    def to_remote(self, t_local_ns: int) -> int:
        """``host_mono`` ns to the remote clock (the inverse of :meth:`to_local`)."""
        t = int(t_local_ns)
        return t + self.offset_ns + int(round(self.drift * (t - self.ref_mono_ns)))

    def remote_minus_local_ns(self, t_local_ns: int) -> int:
        """The fitted remote-minus-``host_mono`` offset at ``t_local_ns``."""
        return self.to_remote(t_local_ns) - int(t_local_ns)

    def uncertainty_at(self, t_local_ns: int) -> float:
        """1-sigma error of a corrected stamp at ``t_local_ns``: grows with the distance from the
        measured window's centre through the drift's uncertainty."""
        dt = float(int(t_local_ns) - self.ref_mono_ns)
        return math.hypot(self.uncertainty_ns, self.drift_sigma * dt)

    def against(self, true_offset_ns: Callable[[int], int]) -> dict[str, float]:
        """This fit against a known true clock (a simulator's), both taken at one instant:
        :attr:`ref_mono_ns`. With drift, offsets at two different instants differ by the
        drift times their distance, which is no error of the fit (20 ppm over 5 minutes: 6 ms).

        Args:
            true_offset_ns: the true remote-minus-``host_mono`` offset at a ``host_mono`` time.

        Returns:
            ``at_host_mono_ns``, the fitted and true offsets (ms) there and their difference
            ``offset_error_ms``; the fitted and true drifts (ppm, the true one over the
            measured window) and ``drift_error_ppm``.
        """
        t = self.ref_mono_ns
        fitted, true = self.remote_minus_local_ns(t), int(true_offset_ns(t))
        span = self.t_last_mono_ns - self.t_first_mono_ns
        true_drift = ((true_offset_ns(self.t_last_mono_ns) - true_offset_ns(self.t_first_mono_ns))
                      / span * 1e6 if span > 0 else float("nan"))
        return {"at_host_mono_ns": t, "fitted_offset_ms": fitted / 1e6,
                "true_offset_ms": true / 1e6, "offset_error_ms": (fitted - true) / 1e6,
                "fitted_drift_ppm": self.drift_ppm, "true_drift_ppm": true_drift,
                "drift_error_ppm": self.drift_ppm - true_drift}

    # -- fitting ----------------------------------------------------------------------------

    @classmethod
    def fit(cls, measurements: Sequence[Measurement], outlier_sigma: float = 3.0, *,
            min_drift_span_s: float = 5.0, sigma_floor_ns: float = 1_000.0,
            max_iter: int = 20) -> ClockModel:
        """Fit offset and drift robustly.

        1. Round-trip gate: measurements whose delay exceeds the median delay by more than
           ``outlier_sigma`` robust sigmas are dropped (queued packets).
        2. A robust start (median of slopes between points half the set apart, median
           intercept), then least squares on the points within ``outlier_sigma`` robust sigmas
           of the line, repeated until the set of points stops changing.

        Drift is fitted only when the used measurements span ``min_drift_span_s`` (else 0).
        ``sigma_floor_ns`` keeps the rejection from biting on noise-free data.

        Raises:
            TimeSyncError: no measurements.
        """
        if not measurements:
            raise TimeSyncError("no clock measurements to fit a clock model to")
        ms = sorted(measurements, key=lambda m: m.t_mono_ns)
        n = len(ms)
        x_int = np.array([m.t_mono_ns for m in ms], dtype=np.int64)
        y_int = np.array([m.remote_minus_mono_ns for m in ms], dtype=np.int64)
        delay = np.array([m.delay_ns for m in ms], dtype=np.float64)
        x0 = int(x_int[n // 2])
        y0 = int(np.sort(y_int)[n // 2])
        x = (x_int - x0).astype(np.float64)
        y = (y_int - y0).astype(np.float64)

        d_sigma = _robust_sigma(delay, sigma_floor_ns)
        gate = delay <= float(np.median(delay)) + outlier_sigma * d_sigma
        min_span_ns = min_drift_span_s * 1e9

        def span(mask: np.ndarray) -> float:
            xs = x[mask]
            return float(xs.max() - xs.min()) if xs.size else 0.0

        a, b = _robust_start(x[gate], y[gate],
                             fit_slope=int(gate.sum()) >= 3 and span(gate) >= min_span_ns)
        keep = gate.copy()
        for _ in range(max_iter):  # least squares on the points near the line, until stable
            r = y - (a + b * x)
            sigma = _robust_sigma(r[keep], sigma_floor_ns)
            new = gate & (np.abs(r) <= outlier_sigma * sigma)
            if new.sum() == 0:
                break
            a, b = cls._lsq(x[new], y[new], fit_slope=span(new) >= min_span_ns and new.sum() >= 3)
            if np.array_equal(new, keep):
                break
            keep = new
        r = y - (a + b * x)
        used = keep
        nu = int(used.sum())
        ru = r[used]
        resid_sigma = float(np.sqrt(np.mean(ru ** 2))) if nu else 0.0
        fit_slope = span(used) >= min_span_ns and nu >= 3
        # standard errors of intercept at the centre and of the slope
        dof = max(nu - (2 if fit_slope else 1), 1)
        s2 = float(np.sum(ru ** 2)) / dof
        xm = float(np.mean(x[used])) if nu else 0.0
        sxx = float(np.sum((x[used] - xm) ** 2)) if nu else 0.0
        drift_sigma = math.sqrt(s2 / sxx) if fit_slope and sxx > 0 else 0.0
        min_delay = float(delay[used].min()) if nu else float(delay.min())
        se_centre = math.sqrt(s2 / max(nu, 1))
        if nu <= 1:  # a single sample: nothing but its own round trip bounds the error
            se_centre = min_delay / 2.0
        # move the reference to the window's centre, where the intercept is best known
        x_ref = x0 + int(round(xm))
        offset = y0 + int(round(a + b * (x_ref - x0)))
        ntp = np.array([m.offset_ns for m in ms], dtype=np.float64)[used]
        if nu < n:
            log.debug("clock model: %d of %d measurements rejected as outliers", n - nu, n)
        return cls(
            offset_ns=offset, drift=float(b), ref_mono_ns=x_ref,
            uncertainty_ns=se_centre, residual_sigma_ns=resid_sigma,
            drift_sigma=drift_sigma, n_used=nu, n_total=n,
            ntp_offset_ns=int(round(float(np.mean(ntp)))) if nu else 0,
            t_first_mono_ns=int(x_int[0]), t_last_mono_ns=int(x_int[-1]),
            min_delay_ns=int(min_delay), asymmetry_bound_ns=int(min_delay // 2))

    @staticmethod
    def _lsq(x: np.ndarray, y: np.ndarray, *, fit_slope: bool) -> tuple[float, float]:
        if not fit_slope:
            return float(np.mean(y)), 0.0
        xm, ym = float(np.mean(x)), float(np.mean(y))
        sxx = float(np.sum((x - xm) ** 2))
        if sxx == 0.0:
            return ym, 0.0
        b = float(np.sum((x - xm) * (y - ym))) / sxx
        return ym - b * xm, b

    # -- persistence ------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain data (session metadata, model files)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClockModel:
        """The inverse of :meth:`to_dict`.

        Raises:
            TimeSyncError: unknown keys.
        """
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise TimeSyncError(f"clock model has unknown keys: {', '.join(sorted(unknown))}")
        return cls(**data)

    def describe(self) -> str:
        """One line for logs and reports."""
        if self.is_identity and self.n_used == 0:
            return "identity (remote stamps are on the host clock)"
        return (f"offset {self.ntp_offset_ns / 1e6:+.3f} ms (remote - local), drift "
                f"{self.drift_ppm:+.3f} ppm, +-{self.uncertainty_ns / 1e3:.1f} us, "
                f"{self.n_used}/{self.n_total} measurements")


def write_measurement(fileobj: IO[str], m: Measurement) -> None:
    """Append one measurement as a JSON line and flush (a killed recorder loses at most the line
    being written)."""
    rec = {"v": CLOCK_LOG_VERSION, **m.to_dict()}
    fileobj.write(json.dumps(rec, separators=(",", ":")) + "\n")
    fileobj.flush()


def write_measurements(path: str | Path, ms: Iterable[Measurement]) -> None:
    """Write a whole clock log (``clock.jsonl``)."""
    with open(path, "w", encoding="utf-8") as f:
        for m in ms:
            write_measurement(f, m)


def read_measurements(path: str | Path) -> list[Measurement]:
    """Read a clock log written by :func:`write_measurement`, with the torn-last-line rule of
    :func:`youbotloc.files.read_log`: a last line without its newline (the recorder was killed
    mid-write) is dropped with a warning.

    Raises:
        TimeSyncError: the file is missing, or a complete line is corrupt (file and line named).
    """
    p = Path(path)

    def parse(_n: int, line: str) -> Measurement | None:
        if not line.strip():
            return None
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict):
                raise TimeSyncError("not a JSON object")
            v = rec.pop("v", CLOCK_LOG_VERSION)
            if v != CLOCK_LOG_VERSION:
                raise TimeSyncError(f"unsupported clock log version {v!r}")
            return Measurement.from_dict(rec)
        except (ValueError, TimeSyncError) as err:
            raise TimeSyncError(f"bad clock measurement: {err}") from err

    try:
        got = read_log(p, parse, error=TimeSyncError)
    except FileNotFoundError:
        raise TimeSyncError(f"{p}: clock log not found") from None
    if got.torn:
        log.warning("%s: skipping a torn last line (no newline)", p)
    return got.items
