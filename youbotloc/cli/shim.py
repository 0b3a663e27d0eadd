"""``youbotloc shim``: run on the youBot PC; stream base/arm samples to the Jetson, answer NTP.

It reads the base (and the arm) with the plugins of the config's ``base:`` and ``arm:``
sections (TMCL serial/CAN, EtherCAT, ...), stamps every sample on this PC's realtime clock
(clock ``remote`` for the Jetson) and serves them to the Jetson's ``shim`` plugins. The same
clock is served over NTP so the Jetson can measure and correct the offset.

``youbotloc shim keygen --out PATH`` makes the pre-shared key both sides name (mode 0600).
Every datagram carries an HMAC made with it; without one the shim streams (integrity only)
but refuses to start with ``--allow-commands``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import threading
import time
from typing import TYPE_CHECKING, Any

from youbotloc import registry
from youbotloc.cli.common import config_from_args, number
from youbotloc.clock import REMOTE, RealtimeClock
from youbotloc.errors import UsageError
from youbotloc.signals import stop_on_signals

if TYPE_CHECKING:
    from youbotloc.drivers.shim import ShimServer

log = logging.getLogger(__name__)

DEFAULT_NTP_PORT = 12300
#: the base read rate when neither --rate nor the base plugin (BaseDriver.read_rate_hz) says
DEFAULT_RATE_HZ = 100.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "shim", help="youBot PC side: stream base/arm samples to the Jetson and answer NTP",
        description="Read the base (and arm) of the set-up on the youBot PC and stream stamped "
                    "samples over UDP to the Jetson's 'shim' base/arm plugins; also answer "
                    "NTP queries on the same clock. Every datagram is authenticated with the "
                    "key that 'youbotloc shim keygen --out PATH' makes (--key or the config's "
                    "shim.key). SIGINT/SIGTERM stop it cleanly.")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="address to bind: the youBot PC's address on the link to the Jetson "
                        "(default 127.0.0.1; 0.0.0.0 only on purpose)")
    p.add_argument("--port", type=number(int, min=1, max=65535), default=47800,
                   help="UDP port for samples (47800)")
    p.add_argument("--ntp-port", type=number(int, min=0, max=65535),
                   default=DEFAULT_NTP_PORT, metavar="PORT",
                   help=f"UDP port of the built-in NTP responder ({DEFAULT_NTP_PORT}; 123 needs "
                        "CAP_NET_BIND_SERVICE and no chronyd on it)")
    p.add_argument("--no-ntp", action="store_true", help="do not answer NTP (chronyd does)")
    p.add_argument("--rate", type=number(float, min=1, max=2000), default=None, metavar="HZ",
                   help="base read rate (default: the base plugin's rate_hz, else 100)")
    p.add_argument("--arm-rate", type=number(float, gt=0, max=2000), default=20.0, metavar="HZ",
                   help="arm read rate (20)")
    p.add_argument("--no-arm", action="store_true", help="stream the base only")
    p.add_argument("--allow-commands", action="store_true",
                   help="obey velocity / arm commands from the authenticated Jetson (off by "
                        "default; needs a key)")
    p.add_argument("--key", default=None, metavar="PATH",
                   help="pre-shared key file (default: the config's shim.key); make one with "
                        "'youbotloc shim keygen --out PATH'")
    p.add_argument("--duration", type=number(float, min=0, max=1e9), default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.set_defaults(func=run)
    sub_shim = p.add_subparsers(dest="shim_command", metavar="keygen")
    k = sub_shim.add_parser(
        "keygen", help="make the pre-shared key of the shim link",
        description="Write a new random key (32 bytes, hex) to PATH with mode 0600; an existing "
                    "file is never overwritten. Copy it to the Jetson the same way (scp, then "
                    "chmod 600) and name it in both configs: the shim's 'shim: {key: PATH}' and "
                    "the Jetson's base/arm 'shim' params 'key: PATH'.")
    k.add_argument("--out", required=True, metavar="PATH", help="key file to create")
    k.set_defaults(func=keygen)


def keygen(args: argparse.Namespace) -> int:
    from youbotloc.drivers.shim import write_key
    path = write_key(args.out)
    print(f"shim: wrote a new key to {path} (mode 0600); give the same file to the Jetson and "
          f"name it in both configs (shim.key, and key: in the base/arm shim params)",
          flush=True)
    return 0


def _check_plugin(kind: str, name: str) -> None:
    if name in ("shim", "ros2"):
        raise UsageError(f"the shim reads the hardware: {kind}.plugin must be a hardware plugin "
                         f"(tmcl_serial, tmcl_can, ethercat, sim), not {name!r}")


def _check_args(args: argparse.Namespace) -> None:
    """Refuse out-of-range numbers with one line (exit 2); warn about a bind to every address."""
    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port must be 1..65535, got {args.port}")
    if args.rate is not None and not 1.0 <= args.rate <= 2000.0:
        raise UsageError(f"--rate must be 1..2000 Hz, got {args.rate}")
    if not (math.isfinite(args.arm_rate) and 0 < args.arm_rate <= 2000.0):
        raise UsageError(f"--arm-rate must be 0..2000 Hz, got {args.arm_rate}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0):
        raise UsageError(f"--duration must be a finite number of seconds, got {args.duration}")
    if args.bind in ("0.0.0.0", "::", ""):
        log.warning("shim: binding %s listens on every interface; name the address of the "
                    "link to the Jetson instead", args.bind or "every address")


def _serve(server: ShimServer, stop: threading.Event, duration_s: float | None) -> None:
    """Wait until ``stop``, the duration or a server error; log the statistics every 10 s and
    print them at the end."""
    t_end = None if duration_s is None else time.monotonic() + duration_s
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
    st = server.stats
    why = ", ".join(f"{k} {v}" for k, v in sorted(st.rejected.items()))
    print(f"shim: stopped ({st.base_sent} base and {st.arm_sent} arm samples, {st.bad} "
          f"packets refused{': ' + why if why else ''})", flush=True)


def run(args: argparse.Namespace) -> int:
    from youbotloc.drivers.shim import KEYGEN_HINT, ShimServer, is_loopback, load_key

    _check_args(args)
    cfg = config_from_args(args)
    key_path = args.key if args.key is not None else cfg.shim.key
    key = load_key(key_path) if key_path else None
    if key is None and args.allow_commands:
        raise UsageError(f"--allow-commands needs a key: {KEYGEN_HINT}, then pass --key PATH "
                         f"(or set shim.key in the config)")
    if key is None and not is_loopback(args.bind):
        log.warning("shim: no key: anyone who reaches %s can read the stream; commands are "
                    "refused (%s)", args.bind, KEYGEN_HINT)
    _check_plugin("base", cfg.base.plugin)
    clock = RealtimeClock(name=REMOTE)
    ctx = registry.DeviceContext(cfg, clock)
    base = registry.create("base", cfg.base, ctx)
    arm = None
    if not args.no_arm:
        _check_plugin("arm", cfg.arm.plugin)
        arm = registry.create("arm", cfg.arm, ctx)
    rate = args.rate or base.read_rate_hz() or DEFAULT_RATE_HZ

    stop = threading.Event()
    signals = contextlib.ExitStack()
    signals.enter_context(stop_on_signals(stop))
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
        server = ShimServer(base, arm, clock=clock, key=key, host=args.bind, port=args.port,
                            rate_hz=rate, arm_rate_hz=args.arm_rate,
                            allow_commands=args.allow_commands,
                            max_subscribers=cfg.shim.max_subscribers).start()
        host, port = server.address
        ntp_text = f", NTP on {ntp.address[0]}:{ntp.address[1]}" if ntp else ""
        print(f"shim: streaming {cfg.base.plugin} base"
              f"{' and ' + cfg.arm.plugin + ' arm' if arm else ''} on {host}:{port} at "
              f"{rate:g} Hz{ntp_text}, {'authenticated' if key else 'no key'}"
              f"{', commands allowed' if args.allow_commands else ''}", flush=True)
        _serve(server, stop, args.duration)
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
        signals.close()
