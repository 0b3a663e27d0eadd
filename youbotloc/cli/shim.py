"""``youbotloc shim``: run on the youBot PC; stream base/arm samples to the Jetson, answer NTP.

It reads the base (and the arm) with the plugins of the config's ``base:`` and ``arm:``
sections (TMCL serial/CAN, EtherCAT, ...), stamps every sample on this PC's realtime clock
(clock ``remote`` for the Jetson) and serves them to the Jetson's ``shim`` plugins. The same
clock is served over NTP so the Jetson can measure and correct the offset.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from typing import Any

from youbotloc.cli.common import config_from_args

log = logging.getLogger(__name__)

DEFAULT_NTP_PORT = 12300


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "shim", help="youBot PC side: stream base/arm samples to the Jetson and answer NTP",
        description="Read the base (and arm) of the set-up on the youBot PC and stream stamped "
                    "samples over UDP to the Jetson's 'shim' base/arm plugins; also answer "
                    "NTP queries on the same clock. SIGINT/SIGTERM stop it cleanly.")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="address to bind: the youBot PC's address on the link to the Jetson "
                        "(default 127.0.0.1; 0.0.0.0 only on purpose)")
    p.add_argument("--port", type=int, default=47800, help="UDP port for samples (47800)")
    p.add_argument("--ntp-port", type=int, default=DEFAULT_NTP_PORT, metavar="PORT",
                   help=f"UDP port of the built-in NTP responder ({DEFAULT_NTP_PORT}; 123 needs "
                        "CAP_NET_BIND_SERVICE and no chronyd on it)")
    p.add_argument("--no-ntp", action="store_true", help="do not answer NTP (chronyd does)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="base read rate (default: the base plugin's rate_hz, else 100)")
    p.add_argument("--arm-rate", type=float, default=20.0, metavar="HZ",
                   help="arm read rate (20)")
    p.add_argument("--no-arm", action="store_true", help="stream the base only")
    p.add_argument("--allow-commands", action="store_true",
                   help="obey velocity / arm commands from the Jetson (off by default)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.set_defaults(func=run)


def _check_plugin(kind: str, name: str) -> None:
    from youbotloc.errors import UsageError
    if name in ("shim", "ros2"):
        raise UsageError(f"the shim reads the hardware: {kind}.plugin must be a hardware plugin "
                         f"(tmcl_serial, tmcl_can, ethercat, sim), not {name!r}")


def run(args: argparse.Namespace) -> int:
    from youbotloc import registry
    from youbotloc.clock import REMOTE, RealtimeClock
    from youbotloc.drivers.shim import ShimServer
    from youbotloc.errors import UsageError

    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port must be 1..65535, got {args.port}")
    if args.rate is not None and not 1.0 <= args.rate <= 2000.0:
        raise UsageError(f"--rate must be 1..2000 Hz, got {args.rate}")
    if args.arm_rate <= 0:
        raise UsageError("--arm-rate must be positive")
    cfg = config_from_args(args)
    _check_plugin("base", cfg.base.plugin)
    clock = RealtimeClock(name=REMOTE)
    ctx = registry.DeviceContext(cfg, clock)
    base = registry.create("base", cfg.base, ctx)
    arm = None
    if not args.no_arm:
        _check_plugin("arm", cfg.arm.plugin)
        arm = registry.create("arm", cfg.arm, ctx)
    rate = args.rate or float(getattr(getattr(base, "config", None), "rate_hz", 100.0) or 100.0)

    stop = threading.Event()
    old = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            old[sig] = signal.signal(sig, lambda *_: stop.set())
        except ValueError:  # not the main thread (tests)
            pass
    ntp: Any = None
    opened: list[Any] = []
    server = None
    try:
        for dev in (base, arm):
            if dev is not None:
                dev.open()
                opened.append(dev)
        if not args.no_ntp:
            try:
                from youbotloc.timesync.server import NtpServer
            except ImportError:
                log.warning("NTP responder not available in this build; use chronyd")
            else:
                ntp = NtpServer(clock, host=args.bind, port=args.ntp_port).start()
        server = ShimServer(base, arm, clock=clock, host=args.bind, port=args.port,
                            rate_hz=rate, arm_rate_hz=args.arm_rate,
                            allow_commands=args.allow_commands).start()
        host, port = server.address
        ntp_text = f", NTP on {ntp.address[0]}:{ntp.address[1]}" if ntp else ""
        print(f"shim: streaming {cfg.base.plugin} base"
              f"{' and ' + cfg.arm.plugin + ' arm' if arm else ''} on {host}:{port} at "
              f"{rate:g} Hz{ntp_text}", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        last_log = time.monotonic()
        while not stop.is_set():
            if server.error is not None:
                raise server.error
            if t_end is not None and time.monotonic() >= t_end:
                break
            stop.wait(0.1)
            if time.monotonic() - last_log >= 10.0:
                last_log = time.monotonic()
                log.info("shim: %s", server.stats)
        print(f"shim: stopped ({server.stats.base_sent} base and {server.stats.arm_sent} arm "
              f"samples, {server.stats.bad} bad packets)", flush=True)
        return 0
    finally:
        if server is not None:
            server.stop()
        if ntp is not None:
            ntp.stop()
        for dev in reversed(opened):
            try:
                dev.close()
            except Exception as err:
                log.warning("closing %s: %s", type(dev).__name__, err)
        for sig, handler in old.items():
            signal.signal(sig, handler)
