"""``youbotloc timesync``: measure the remote clock, serve NTP, refit a session's clock log.

* ``timesync check [HOST[:PORT]|sim]``: offset, delay, jitter, stratum and drift over a short
  window; exit 1 when the offset is above ``--max-offset-ms``.
* ``timesync serve``: a minimal NTP server (for a youBot PC without chrony or the shim).
* ``timesync fit CLOCK_JSONL``: the clock model a recording's stored measurements give.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from pathlib import Path
from typing import Any

from youbotloc.cli.common import config_from_args, number
from youbotloc.clock import Clock, MonotonicClock, RealtimeClock
from youbotloc.config import Config, TimesyncConfig
from youbotloc.errors import TimeSyncError, UsageError
from youbotloc.registry import DeviceContext
from youbotloc.signals import stop_on_signals
from youbotloc.timesync.check import check
from youbotloc.timesync.chrony import read_tracking
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.model import ClockModel, read_measurements
from youbotloc.timesync.transport import UdpTransport, make_transport, parse_hostport


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("timesync", help="measure and correct the youBot PC's clock offset",
                       description="Measure the offset of the youBot PC's clock over NTP, serve "
                                   "NTP, or refit a recording's clock log.")
    tsub = p.add_subparsers(dest="timesync_cmd", metavar="COMMAND")
    tsub.required = True

    c = tsub.add_parser("check", help="offset, delay, jitter, stratum and drift to a server",
                        description="Query an NTP server COUNT times and report offset (remote "
                                    "minus local; positive: the remote clock is ahead), round "
                                    "trip, jitter, stratum and drift. Exit 1 when |offset| is "
                                    "above --max-offset-ms, 2 when the server cannot be "
                                    "measured.")
    c.add_argument("target", nargs="?", default=None, metavar="HOST[:PORT]",
                   help="NTP server (port 123 by default), or 'sim' for the simulated youBot "
                        "PC; default: timesync.remote of the config")
    c.add_argument("--count", type=number(int, min=1, max=100_000), default=16,
                   help="samples (default 16)")
    c.add_argument("--interval", type=number(float, min=0, max=3600), default=0.25,
                   help="seconds between samples (default 0.25)")
    c.add_argument("--burst", type=number(int, min=1, max=64), default=None,
                   help="exchanges per sample, the minimum-delay one kept (default "
                        "timesync.burst)")
    c.add_argument("--timeout", type=number(float, gt=0, max=30), default=None,
                   help="seconds to wait for each reply (default timesync.timeout_s)")
    c.add_argument("--max-offset-ms", type=number(float, gt=0, max=1e9), default=None,
                   help="fail above this |offset| (default timesync.max_offset_ms)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=run_check)

    s = tsub.add_parser("serve", help="answer NTP queries with this machine's clock",
                        description="A minimal NTP server (local stratum, never disciplines the "
                                    "clock). Ports below 1024 need root.")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    s.add_argument("--port", type=number(int, min=0, max=65535), default=123,
                   help="UDP port (default 123; 0 picks one)")
    s.add_argument("--stratum", type=number(int, min=1, max=15), default=8,
                   help="stratum to announce (default 8)")
    s.add_argument("--duration", type=number(float, gt=0, max=1e9), default=None,
                   help="stop after this many seconds (default: until Ctrl-C)")
    s.set_defaults(func=run_serve)

    f = tsub.add_parser("fit", help="the clock model of a recording's clock.jsonl",
                        description="Refit offset and drift from a stored clock log (a session "
                                    "folder or its clock.jsonl), as 'dataset build' does.")
    f.add_argument("path", help="session folder or clock.jsonl")
    f.add_argument("--outlier-sigma", type=number(float, gt=0, max=1e6), default=None,
                   help="default timesync.outlier_sigma")
    f.add_argument("--json", action="store_true", help="print the model as JSON")
    f.set_defaults(func=run_fit)


# -- check ------------------------------------------------------------------------------------

def _client_for(target: str, cfg: Config) -> tuple[SntpClient, Clock]:
    """The client and the clock to pace samples on, for ``target``."""
    tcfg = TimesyncConfig(remote=target, timeout_s=cfg.timesync.timeout_s)
    if target.strip().lower() == "sim":
        from youbotloc.sim.world import get_world
        ctx = DeviceContext.for_config(cfg)
        get_world(ctx)
        transport = make_transport(tcfg, ctx)
        assert transport is not None
        return SntpClient(transport, ctx.clock, ctx.clock, server="sim"), ctx.clock
    if target.strip().lower() == "none":
        raise UsageError("timesync.remote is 'none' (no remote clock); name a HOST[:PORT]")
    host, port = parse_hostport(target)
    mono = MonotonicClock()
    return SntpClient(UdpTransport(host, port), RealtimeClock(), mono), mono


def format_report(r: dict[str, Any]) -> str:
    """The human-readable ``timesync check`` report."""
    ms = 1e6
    lines = [f"server   {r['server']}  stratum {r['stratum']}  ref {r['ref_id']}"]
    lines.append("  #   offset ms    delay ms")
    for i, s in enumerate(r["samples"], 1):
        lines.append(f"{i:3d}  {s['offset_ns'] / ms:+10.3f}  {s['delay_ns'] / ms:10.3f}")
    ahead = "remote ahead" if r["offset_ns"] > 0 else "remote behind"
    lines.append(f"offset   {r['offset_ns'] / ms:+.3f} ms (remote - local, {ahead}; robust mean "
                 f"of {r['used']} samples)")
    lines.append(f"         min-delay sample {r['min_delay_offset_ns'] / ms:+.3f} ms, median "
                 f"{r['median_offset_ns'] / ms:+.3f} ms")
    lines.append(f"path     up to {r['asymmetry_bound_ns'] / ms:.3f} ms more if it is one-sided "
                 "(NTP cannot see asymmetry)")
    lines.append(f"delay    {r['delay_ns'] / ms:.3f} ms min, {r['median_delay_ns'] / ms:.3f} ms "
                 "median")
    lines.append(f"jitter   {r['jitter_ns'] / ms:.3f} ms")
    if r["drift_ppm"] is None:
        lines.append(f"drift    (window {r['window_s']:.1f} s too short)")
    else:
        lines.append(f"drift    {r['drift_ppm']:+.2f} ppm +- {r['drift_sigma_ppm']:.2f} over "
                     f"{r['window_s']:.1f} s")
    if r["lost"]:
        lines.append(f"lost     {r['lost']} of {r['lost'] + len(r['samples'])}: "
                     f"{r['errors'][-1]}")
    c = r["chrony"]
    if c is None:
        lines.append("chrony   not running here (no local view)")
    else:
        lines.append(f"chrony   local chronyd: {c['name'] or c['ref_id']} stratum {c['stratum']}, "
                     f"NTP time - system {c['ntp_offset_ns'] / ms:+.3f} ms, leap {c['leap']}")
    verdict = "ok" if r["ok"] else "FAIL"
    lines.append(f"result   {verdict}: |offset| {abs(r['offset_ns']) / ms:.3f} ms "
                 f"{'<=' if r['ok'] else '>'} {r['max_offset_ms']:g} ms")
    return "\n".join(lines)


def run_check(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.count < 1:
        raise UsageError("--count must be at least 1")
    burst = cfg.timesync.burst if args.burst is None else args.burst
    if burst < 1:
        raise UsageError("--burst must be at least 1")
    if not (math.isfinite(args.interval) and args.interval >= 0):
        raise UsageError("--interval must be a finite number >= 0")
    target = args.target or cfg.timesync.remote
    client, clock = _client_for(target, cfg)
    if args.timeout is not None:
        if not (math.isfinite(args.timeout) and args.timeout > 0):
            raise UsageError("--timeout must be a positive number of seconds")
        client.timeout_s = args.timeout
    max_ms = cfg.timesync.max_offset_ms if args.max_offset_ms is None else args.max_offset_ms
    chrony = read_tracking() if target.strip().lower() != "sim" else None
    report = check(client, clock, count=args.count, interval_s=args.interval, burst=burst,
                   max_offset_ms=max_ms, chrony=chrony,
                   outlier_sigma=cfg.timesync.outlier_sigma)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    return 0 if report["ok"] else 1


# -- serve ------------------------------------------------------------------------------------

def run_serve(args: argparse.Namespace) -> int:
    from youbotloc.timesync.server import NtpServer
    if not 1 <= args.stratum <= 15:
        raise UsageError("--stratum must be 1..15")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {args.port}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be a positive number of seconds, got {args.duration}")
    srv = NtpServer(RealtimeClock(), host=args.host, port=args.port, stratum=args.stratum)
    stop = threading.Event()
    with srv, stop_on_signals(stop):
        host, port = srv.address
        print(f"serving NTP on {host}:{port} (stratum {args.stratum}); Ctrl-C stops",
              file=sys.stderr, flush=True)
        try:
            stop.wait(args.duration)
        except KeyboardInterrupt:
            pass
    print(f"answered {srv.stats.replies} queries, dropped {srv.stats.bad} bad packets",
          file=sys.stderr, flush=True)
    return 0


# -- fit --------------------------------------------------------------------------------------

def run_fit(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    path = Path(args.path)
    if path.is_dir():
        path = path / "clock.jsonl"
    ms = read_measurements(path)
    if not ms:
        raise TimeSyncError(f"{path}: no measurements (remote 'none' or no reply ever came)")
    sigma = cfg.timesync.outlier_sigma if args.outlier_sigma is None else args.outlier_sigma
    if sigma <= 0:
        raise UsageError("--outlier-sigma must be positive")
    model = ClockModel.fit(ms, sigma)
    if args.json:
        print(json.dumps(model.to_dict(), indent=2))
    else:
        print(f"{path}: {model.describe()}")
        print(f"  remote - host_mono offset {model.offset_ns} ns at host_mono "
              f"{model.ref_mono_ns}, drift {model.drift_ppm:+.4f} ppm "
              f"+- {model.drift_sigma * 1e6:.4f}")
        print(f"  residual sigma {model.residual_sigma_ns / 1e3:.1f} us, min round trip "
              f"{model.min_delay_ns / 1e3:.1f} us, window "
              f"{(model.t_last_mono_ns - model.t_first_mono_ns) / 1e9:.1f} s")
    return 0
