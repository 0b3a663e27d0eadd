"""A short measurement window against an NTP server: what ``timesync check`` and ``doctor``
report (offset, delay, jitter, stratum, drift, and the local chronyd's view beside them).

The offset reported is the robust clock model's (:meth:`ClockModel.fit` over the window's
samples, each the minimum-delay exchange of its burst): the mean of the samples the round-trip
gate and the residual rejection keep. With jitter, one sample's error spreads over half the
jitter of both directions, and the minimum-delay sample of a short window is little better;
the mean of the window shrinks it by the square root of the samples (the table of
``bench/netfault.py``). The minimum-delay sample is reported beside it.
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from youbotloc.clock import Clock, s_to_ns
from youbotloc.errors import TimeSyncError
from youbotloc.timesync.chrony import ChronyTracking
from youbotloc.timesync.client import Measurement
from youbotloc.timesync.errors import KissOfDeathError
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.monitor import BurstClient


def jitter_ns(offsets: list[int]) -> float:
    """RMS of successive offset differences (0 for fewer than two)."""
    if len(offsets) < 2:
        return 0.0
    d = [b - a for a, b in zip(offsets, offsets[1:])]
    return math.sqrt(sum(x * x for x in d) / len(d))


def check(client: BurstClient, clock: Clock, *, count: int, interval_s: float, burst: int,
          max_offset_ms: float, chrony: ChronyTracking | None = None,
          outlier_sigma: float = 3.0) -> dict[str, Any]:
    """Measure and summarise (the ``timesync check`` report as plain data).

    ``offset_ns`` is the robust model's estimate over the window (see the module);
    ``min_delay_offset_ns`` the offset of the sample with the smallest round trip.

    Raises:
        TimeSyncError: no sample succeeded (the last error).
    """
    samples: list[Measurement] = []
    errors: list[str] = []
    last: TimeSyncError | None = None
    t_next = clock.now_ns()
    for i in range(count):
        if i:
            t_next += s_to_ns(interval_s)
            clock.sleep_until_ns(t_next)
        try:
            samples.append(client.burst(burst))
        except TimeSyncError as err:
            if isinstance(err, KissOfDeathError):
                raise
            errors.append(str(err))
            last = err
    if not samples:
        assert last is not None
        raise last
    for a, b in zip(samples, samples[1:]):
        # each request leaves after the previous reply arrived, so the server's clock must
        # read later; a step back means it was reset, and no offset from it can be trusted
        if b.t2_unix_ns < a.t3_unix_ns:
            raise TimeSyncError(f"{b.server}: server time went backwards by "
                                f"{(a.t3_unix_ns - b.t2_unix_ns) / 1e6:.3f} ms between two "
                                "samples (its clock was stepped); measure again later")
    best = min(samples, key=lambda m: m.delay_ns)
    offsets = [m.offset_ns for m in samples]
    model = ClockModel.fit(samples, outlier_sigma,
                           min_drift_span_s=min(1.0, interval_s * (count - 1) / 2),
                           sigma_floor_ns=1_000.0)
    span_ns = samples[-1].t_mono_ns - samples[0].t_mono_ns
    offset = model.ntp_offset_ns
    ok = abs(offset) <= max_offset_ms * 1e6
    return {
        "server": best.server, "stratum": best.stratum, "ref_id": best.ref_id,
        "samples": [m.to_dict() for m in samples], "lost": len(errors), "errors": errors,
        "offset_ns": offset, "used": model.n_used,
        "asymmetry_bound_ns": model.asymmetry_bound_ns,
        "min_delay_offset_ns": best.offset_ns,
        "median_offset_ns": int(statistics.median(offsets)),
        "delay_ns": best.delay_ns, "median_delay_ns": int(statistics.median(
            m.delay_ns for m in samples)),
        "jitter_ns": jitter_ns(offsets),
        "drift_ppm": model.drift_ppm if model.drift != 0.0 else None,
        "drift_sigma_ppm": model.drift_sigma * 1e6, "window_s": span_ns / 1e9,
        "root_dispersion_ns": best.root_dispersion_ns,
        "chrony": None if chrony is None else {
            "ref_id": chrony.ref_id, "name": chrony.name, "stratum": chrony.stratum,
            "ntp_offset_ns": chrony.ntp_offset_ns, "system_time_s": chrony.system_time_ns / 1e9,
            "last_offset_ns": chrony.last_offset_ns, "rms_offset_ns": chrony.rms_offset_ns,
            "frequency_ppm": chrony.frequency_ppm, "leap": chrony.leap},
        "max_offset_ms": max_offset_ms, "ok": ok,
    }
