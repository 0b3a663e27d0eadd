"""Benchmark: clock-offset error across a faulted network (delay, jitter, loss, asymmetry).

The youBot PC's NTP responder (:class:`~youbotloc.timesync.server.NtpServer`) serves a clock
a known offset ahead of ours (+23.456789 ms, drifting 40 ppm), behind the seeded UDP fault
relay of ``tests/fakes/netfault.py`` on 127.0.0.1. For each row of faults and each seed:

* ``timesync check``'s estimate (:func:`youbotloc.timesync.check.check`, 16 samples of
  bursts of 4, the command's defaults but 50 ms apart), and beside it, as the baseline, the
  offset of its single minimum-delay sample (what ``check`` reported before);
* the recorder's clock model: :class:`~youbotloc.record.clocksync.ClockLink` measuring across
  the relay (bursts of 4, every 20 ms instead of 2 s) until it has 30 measurements, refitted
  as ``dataset build`` does; its error is the fitted remote-minus-``host_mono`` offset at the
  window's centre minus the truth.

Each cell is the largest absolute error over the seeds (ms). "asym/2" is half the mean
asymmetry of the row's delays, the error no NTP client can see or remove; "bound" the largest
``asymmetry_bound`` the model reported (half the smallest round trip).

Run: ``python bench/netfault.py`` (about 2.5 minutes); ``--seeds N``; ``--quick`` (1 seed);
``--rows target`` (the two target rows only).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fakes.netfault import FaultRelay, Faults
from tests.fakes.waiting import wait_until
from youbotloc.clock import DriftingClock, MonotonicClock, RealtimeClock
from youbotloc.config.timesync import TimesyncConfig
from youbotloc.record.clocksync import ClockLink, fit_clock_model
from youbotloc.timesync.check import check
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.server import NtpServer
from youbotloc.timesync.transport import UdpTransport

MS = 1e6
OFFSET_NS = 23_456_789
DRIFT_PPM = 40.0


@dataclass(frozen=True)
class Row:
    name: str
    to_server: Faults
    to_client: Faults

    @property
    def half_asymmetry_ms(self) -> float:
        def mean(f: Faults) -> float:  # clipping at 0 moves the mean
            lo, hi = f.delay_s - f.jitter_s, f.delay_s + f.jitter_s
            if lo >= 0 or hi <= 0:
                return max(0.0, f.delay_s)
            return hi * hi / (4 * f.jitter_s)
        return (mean(self.to_server) - mean(self.to_client)) / 2 * 1e3


def _f(delay_ms: float, jitter_ms: float = 0.0, loss: float = 0.0, dup: float = 0.0,
       reorder: float = 0.0) -> Faults:
    return Faults(delay_s=delay_ms / 1e3, jitter_s=jitter_ms / 1e3, loss=loss, duplicate=dup,
                  reorder=reorder, reorder_s=0.005)


def _sym(name: str, f: Faults) -> Row:
    return Row(name, f, f)


ROWS = [
    _sym("clean loopback", _f(0)),
    _sym("5 ms each way", _f(5)),
    _sym("5 +- 1 ms", _f(5, 1)),
    _sym("5 +- 2 ms, 10 % loss (target)", _f(5, 2, 0.1)),
    _sym("5 +- 2 ms, 30 % loss", _f(5, 2, 0.3)),
    _sym("5 +- 4 ms, 10 % loss", _f(5, 4, 0.1)),
    _sym("5 +- 2 ms, 10 % loss, 20 % dup + reorder", _f(5, 2, 0.1, 0.2, 0.2)),
    Row("asymmetric 2 / 0 ms", _f(2), _f(0)),
    Row("asymmetric 10 / 0 ms (target)", _f(10), _f(0)),
    Row("asymmetric 12 +- 2 / 2 +- 2 ms, 10 % loss", _f(12, 2, 0.1), _f(2, 2, 0.1)),
]


def _model_error_ms(model: ClockModel, remote: DriftingClock) -> float:
    rmm = RealtimeClock().now_ns() - MonotonicClock().now_ns()
    truth = remote.from_base(model.ref_mono_ns + rmm) - model.ref_mono_ns
    return (model.remote_minus_local_ns(model.ref_mono_ns) - truth) / MS


def one(row: Row, seed: int) -> dict[str, float]:
    """The errors (ms) of one seed of one row."""
    remote = DriftingClock(RealtimeClock(), offset_ns=OFFSET_NS, drift_ppm=DRIFT_PPM)
    mono = MonotonicClock()
    with NtpServer(remote, port=0) as srv, FaultRelay(
            srv.address, to_server=row.to_server, to_client=row.to_client, seed=seed) as relay:
        client = SntpClient(UdpTransport(*relay.address), RealtimeClock(), mono, timeout_s=0.1)
        r = check(client, mono, count=16, interval_s=0.05, burst=4, max_offset_ms=1e3)
        first, last = r["samples"][0], r["samples"][-1]
        mid = (first["t1_unix_ns"] + last["t4_unix_ns"]) // 2
        truth = remote.from_base(mid) - mid
        link = ClockLink(client, mono, interval_s=0.02, burst=4)
        link.start()
        try:
            wait_until(lambda: len(link.measurements) >= 30, 60.0)
        finally:
            link.halt()
            link.stop()
        model = fit_clock_model(link.measurements, TimesyncConfig().outlier_sigma)
        assert isinstance(model, ClockModel)
    return {"check": (r["offset_ns"] - truth) / MS,
            "min_delay": (r["min_delay_offset_ns"] - truth) / MS,
            "recorder": _model_error_ms(model, remote),
            "bound": max(r["asymmetry_bound_ns"], model.asymmetry_bound_ns) / MS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per row (default 3)")
    ap.add_argument("--quick", action="store_true", help="one seed per row")
    ap.add_argument("--rows", default="", metavar="TEXT",
                    help="only the rows whose name contains TEXT (e.g. target)")
    args = ap.parse_args()
    seeds = 1 if args.quick else max(1, args.seeds)
    t0 = time.monotonic()
    print(f"offset error (ms), largest |error| over {seeds} seed(s); truth +23.457 ms, "
          "40 ppm; check: 16 x burst 4; recorder: 30 x burst 4, refit")
    print()
    head = ("| faults (each way unless two are given) | check | min-delay sample | "
            "recorder model | asym/2 | bound |")
    print(head)
    print("|" + "|".join("---" for _ in range(head.count("|") - 1)) + "|")
    for row in (r for r in ROWS if args.rows in r.name):
        res = [one(row, seed) for seed in range(1, seeds + 1)]

        def worst(key: str, res: list[dict[str, float]] = res) -> str:
            vals = [r[key] for r in res]
            w = max(vals, key=abs)
            return f"{w:+.3f}" if len(vals) == 1 else (
                f"{w:+.3f} (mean {statistics.fmean(vals):+.3f})")

        bound = max(r["bound"] for r in res)
        print(f"| {row.name} | {worst('check')} | {worst('min_delay')} | {worst('recorder')} "
              f"| {row.half_asymmetry_ms:.3f} | {bound:.3f} |", flush=True)
    print()
    print(f"targets: |error| <= 0.5 ms at 5 +- 2 ms, 10 % loss; <= half the asymmetry (+0.5 ms "
          f"allowance) at 10 / 0 ms. {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
