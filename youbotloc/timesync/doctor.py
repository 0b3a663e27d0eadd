"""``youbotloc doctor`` checks for time sync: the offset to the configured remote, and the local
chronyd's own view."""

from __future__ import annotations

import logging
from collections.abc import Callable

from youbotloc import registry
from youbotloc.clock import Clock, MonotonicClock, RealtimeClock, VirtualClock
from youbotloc.config import Config
from youbotloc.doctor import Check
from youbotloc.errors import TimeSyncError, YoubotlocError
from youbotloc.interfaces import Device
from youbotloc.registry import DeviceContext
from youbotloc.timesync.check import check
from youbotloc.timesync.chrony import ChronyTracking, read_tracking
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.transport import SIM_WORLD_KEY, NtpPeerHost, UdpTransport, parse_hostport

log = logging.getLogger(__name__)

FIX_UNREACHABLE = ("start an NTP server on the youBot PC (chronyd with 'allow' and 'local "
                   "stratum 8', or 'youbotloc shim', which answers NTP), open its UDP port, and "
                   "check timesync.remote")
FIX_OFFSET = ("synchronise the clocks: chrony server on the Jetson, chrony client on the youBot "
              "PC (youbotloc still corrects recorded stamps, but live odometry is off by this)")


def _sim_client(cfg: Config) -> tuple[SntpClient, Clock, Callable[[], None]]:
    """A client of the simulated youBot PC, made the way the sim plugins make their world."""
    clock = VirtualClock(RealtimeClock().now_ns())
    ctx = DeviceContext(cfg, clock)
    dev: Device | None = None
    if ctx.peek(SIM_WORLD_KEY) is None:
        for kind, spec in (("base", cfg.base), ("arm", cfg.arm), ("camera", cfg.camera)):
            if spec.plugin == "sim":
                dev = registry.create(kind, spec, ctx)
                break
    world: NtpPeerHost | None = ctx.peek(SIM_WORLD_KEY)
    if world is None:
        raise TimeSyncError("timesync.remote is 'sim' but no device is simulated")
    transport = world.ntp_transport()

    def close() -> None:
        if dev is not None:
            try:
                dev.close()
            except Exception:
                log.debug("closing the simulated device failed", exc_info=True)

    return SntpClient(transport, clock, clock, server="sim"), clock, close


def offset_check(cfg: Config, *, count: int = 4, interval_s: float = 0.1) -> Check:
    """Measure the configured remote and compare with ``timesync.max_offset_ms``."""
    remote = cfg.timesync.remote.strip()
    name = f"clock offset to {remote}"
    if remote.lower() == "none":
        return Check(name, "skip", "timesync.remote is 'none': remote stamps are on this clock")
    close: Callable[[], None] = lambda: None  # noqa: E731
    try:
        if remote.lower() == "sim":
            client, clock, close = _sim_client(cfg)
        else:
            host, port = parse_hostport(remote)
            client = SntpClient(UdpTransport(host, port), RealtimeClock(), MonotonicClock(),
                                timeout_s=cfg.timesync.timeout_s)
            clock = MonotonicClock()
        r = check(client, clock, count=count, interval_s=interval_s, burst=cfg.timesync.burst,
                  max_offset_ms=cfg.timesync.max_offset_ms,
                  outlier_sigma=cfg.timesync.outlier_sigma)
    except YoubotlocError as err:
        return Check(name, "fail", str(err), FIX_UNREACHABLE)
    finally:
        close()
    detail = (f"{r['offset_ns'] / 1e6:+.3f} ms (remote - local), delay "
              f"{r['delay_ns'] / 1e6:.3f} ms, jitter {r['jitter_ns'] / 1e6:.3f} ms, stratum "
              f"{r['stratum']} (limit {cfg.timesync.max_offset_ms:g} ms)")
    if r["ok"]:
        return Check(name, "ok", detail)
    if remote.lower() == "sim":  # the simulated offset is deliberate (sim.remote_clock_offset_s)
        return Check(name, "warn", detail + "; simulated on purpose, corrected in recordings",
                     "set sim.remote_clock_offset_s to 0 for a synchronised simulated youBot PC")
    return Check(name, "fail", detail, FIX_OFFSET)


def chrony_check(tracking: ChronyTracking | None) -> Check:
    """The local chronyd's view (skip when it does not run here)."""
    if tracking is None:
        return Check("chrony on this machine", "skip", "chronyd is not running (or chronyc is "
                     "not installed)")
    if not tracking.synchronised:
        return Check("chrony on this machine", "warn", tracking.describe(),
                     "chronyd has no usable source; check its 'server' lines")
    return Check("chrony on this machine", "ok", tracking.describe())


def doctor_checks(cfg: Config) -> list[Check]:
    """Offset to ``cfg.timesync.remote`` below ``max_offset_ms``, and chrony's view."""
    return [offset_check(cfg), chrony_check(read_tracking())]
