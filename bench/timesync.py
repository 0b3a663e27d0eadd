"""Benchmark: how well remote timestamps are corrected, and how our SNTP offsets compare with
chrony's own view.

1. Simulated world (virtual time): the youBot PC's clock is ``SimWorld.remote_clock`` (a
   DriftingClock whose ``to_base`` is the truth). We measure it over the simulated network for
   ``--minutes`` of virtual time, fit the clock model, and compare the residual error of
   corrected stamps against the truth with: no correction, a single-offset correction (first
   measurement only, no drift), the live model (fitted on what was known at each stamp), and
   the offline refit (what ``dataset build`` does from ``clock.jsonl``), and a plain least-squares
   fit without outlier rejection. A second run adds
   queued packets (outliers) to show the robust fit's effect.
2. Loopback chrony (if chronyd and faketime are installed): a chronyd server under
   ``faketime +2.5s`` and a chronyd client of it. Our SNTP offsets (single and burst-of-4) are
   compared with the known 2.5 s and with the client chronyd's own ``chronyc tracking``.

Run: ``python bench/timesync.py`` (about a minute); ``--quick`` for a shorter run.
"""

from __future__ import annotations

import argparse
import contextlib
import random
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from youbotloc.clock import MonotonicClock, RealtimeClock, VirtualClock
from youbotloc.config import default_config
from youbotloc.timesync.client import Measurement, SntpClient
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.transport import Transport, UdpTransport


class QueuedTransport:
    """Wraps a transport and holds a fraction of replies in a 'queue' for extra milliseconds
    on the way back (a busy Wi-Fi link), on the host clock."""

    def __init__(self, inner: object, clock: VirtualClock, p: float, max_ms: float,
                 seed: int = 1) -> None:
        self.inner, self.clock, self.p, self.max_ms = inner, clock, p, max_ms
        self.rng = random.Random(seed)
        self.name = "sim+queue"

    def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
        reply = self.inner.exchange(request, timeout_s)  # type: ignore[attr-defined]
        if reply is not None and self.rng.random() < self.p:
            self.clock.advance(int(self.rng.uniform(1.0, self.max_ms) * 1e6))
        return reply


def stats_us(err_ns: np.ndarray) -> tuple[float, float, float]:
    a = np.abs(err_ns.astype(np.float64)) / 1e3
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


def sim_run(minutes: float, interval_s: float, burst: int, queued: float) -> dict[str, tuple]:
    from youbotloc.sim.world import SIM_EPOCH_NS, SimWorld
    cfg = default_config()
    clock = VirtualClock(SIM_EPOCH_NS)
    world = SimWorld.from_config(cfg, clock)
    transport: Transport = world.ntp_transport()
    if queued:
        transport = QueuedTransport(transport, clock, queued, 15.0)
    client = SntpClient(transport, clock, clock, server="sim")
    ms: list[Measurement] = []
    live: list[tuple[int, ClockModel]] = []  # (valid from, model)
    t_end = clock.now_ns() + int(minutes * 60e9)
    while clock.now_ns() < t_end:
        ms.append(client.burst(burst))
        live.append((clock.now_ns(), ClockModel.fit(ms[-300:], cfg.timesync.outlier_sigma)))
        clock.advance(int(interval_s * 1e9))
    offline = ClockModel.fit(ms, cfg.timesync.outlier_sigma)
    rng = np.random.default_rng(7)
    t_host = np.sort(rng.integers(live[0][0], t_end, 20_000))
    remote = world.remote_clock
    t_remote = np.array([remote.from_base(int(t)) for t in t_host], dtype=np.int64)
    truth = np.array([remote.to_base(int(r)) for r in t_remote], dtype=np.int64)
    first = ms[0].remote_minus_mono_ns
    starts = [s for s, _ in live]
    live_local = np.array([live[max(0, int(np.searchsorted(starts, int(t), "right")) - 1)][1]
                           .to_local(int(r)) for t, r in zip(t_host, t_remote)], dtype=np.int64)
    return {
        "none": stats_us(t_remote - truth),
        "first offset": stats_us((t_remote - first) - truth),
        "live model": stats_us(live_local - truth),
        "offline refit": stats_us(offline.to_local_array(t_remote) - truth),
        "plain lsq": stats_us(ClockModel.fit(ms, 1e12).to_local_array(t_remote) - truth),
        "_model": (offline.drift_ppm, cfg.sim.remote_clock_drift_ppm, offline.uncertainty_ns,
                   offline.n_used, offline.n_total),
    }


def print_sim(title: str, res: dict[str, tuple]) -> None:
    print(f"\n{title}")
    print(f"  {'correction':14s} {'median us':>12s} {'p95 us':>12s} {'max us':>12s} "
          f"{'ratio (median vs offline)':>26s}")
    base = max(res["offline refit"][0], 1e-3)
    for k in ("none", "first offset", "plain lsq", "live model", "offline refit"):
        med, p95, mx = res[k]
        print(f"  {k:14s} {med:12.1f} {p95:12.1f} {mx:12.1f} {med / base:26.1f}x")
    d, dtrue, unc, nu, nt = res["_model"]
    print(f"  fitted drift {d:+.3f} ppm (true {dtrue:+.3f}), stated uncertainty "
          f"{unc / 1e3:.1f} us, {nu}/{nt} measurements used")


def chrony_run(samples: int) -> None:
    if not (shutil.which("chronyd") and shutil.which("faketime") and shutil.which("chronyc")):
        print("\nchrony comparison skipped: chronyd, chronyc and faketime are needed")
        return
    from tests.fakes.chrony import ChronyClient, ChronyServer
    from youbotloc.timesync.chrony import read_sources, read_tracking
    true = 2_500_000_000
    with tempfile.TemporaryDirectory() as d, contextlib.ExitStack() as stack:
        srv = stack.enter_context(ChronyServer(Path(d), faketime="+2.5s"))
        cli = stack.enter_context(ChronyClient(Path(d), srv.port, poll=-3))
        cli.wait_synchronised(20.0, min_samples_s=2.0)
        client = SntpClient(UdpTransport("127.0.0.1", srv.port), RealtimeClock(),
                            MonotonicClock(), timeout_s=1.0)
        single, burst4, chrony, chrony_raw = [], [], [], []  # type: ignore[var-annotated]
        for _ in range(samples):
            single.append(client.measure().offset_ns - true)
            burst4.append(client.burst(4).offset_ns - true)
            tr = read_tracking(host="127.0.0.1", port=cli.cmdport)
            src = read_sources(host="127.0.0.1", port=cli.cmdport)
            if tr is not None:
                chrony.append(tr.ntp_offset_ns - true)
            if tr is not None and src:
                # a source's sample is relative to chrony's corrected clock
                chrony_raw.append(tr.ntp_offset_ns + src[0].ntp_offset_ns - true)
            time.sleep(0.05)
    print(f"\nloopback chronyd under faketime +2.5 s, {samples} samples (error vs the known "
          "offset, us)")
    print(f"  {'source':22s} {'mean':>9s} {'stdev':>9s} {'max |err|':>10s} "
          f"{'stdev vs chrony':>16s}")
    ch_sd = statistics.pstdev(chrony_raw) if len(chrony_raw) > 1 else 0.0
    for name, xs in (("ours, single", single), ("ours, burst of 4", burst4),
                     ("chrony last sample", chrony_raw), ("chronyc tracking", chrony)):
        if not xs:
            continue
        sd = statistics.pstdev(xs)
        ratio = f"{sd / ch_sd:15.2f}x" if ch_sd else f"{'-':>16s}"
        print(f"  {name:22s} {statistics.mean(xs) / 1e3:9.2f} {sd / 1e3:9.2f} "
              f"{max(abs(x) for x in xs) / 1e3:10.2f} {ratio}")
    print("  (chronyc tracking holds its filtered estimate between updates; 'last sample' is "
          "tracking's system time plus the sources' last measured offset)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shorter run")
    p.add_argument("--minutes", type=float, default=None, help="virtual minutes simulated")
    p.add_argument("--samples", type=int, default=None, help="chrony comparison samples")
    a = p.parse_args()
    minutes = a.minutes or (5.0 if a.quick else 30.0)
    samples = a.samples or (10 if a.quick else 40)
    t0 = time.perf_counter()
    try:
        print_sim(f"simulated youBot PC, {minutes:g} virtual min, burst 4 every 2 s "
                  "(|corrected - true| host time)", sim_run(minutes, 2.0, 4, 0.0))
        print_sim("same with 20% of replies queued 1-15 ms (outliers)",
                  sim_run(minutes, 2.0, 1, 0.2))
    except ImportError as err:
        print(f"simulated part skipped: {err}")
    chrony_run(samples)
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
