"""The SNTP client: one exchange, or a burst keeping the minimum-delay sample.

NTP compares *realtime* clocks, but every local stamp youbotloc stores is on the monotonic
clock (``host_mono``). So each :class:`Measurement` also records ``realtime - monotonic`` read
around the exchange, and the clock model maps remote stamps straight to ``host_mono``. In the
simulation both clocks are the same :class:`~youbotloc.clock.VirtualClock` (that difference is 0).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from youbotloc.clock import Clock, RealtimeClock
from youbotloc.errors import TimeSyncError
from youbotloc.timesync import sntp
from youbotloc.timesync.errors import BadReplyError, KissOfDeathError, NoReplyError
from youbotloc.timesync.transport import Transport, make_transport

if TYPE_CHECKING:
    from youbotloc.config import TimesyncConfig
    from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Measurement:
    """One NTP exchange.

    Attributes:
        t1_unix_ns: local realtime when the request left.
        t2_unix_ns: remote clock when the request arrived.
        t3_unix_ns: remote clock when the reply left.
        t4_unix_ns: local realtime when the reply arrived.
        t_mono_ns: local monotonic (``host_mono``) time of the exchange's midpoint.
        realtime_minus_mono_ns: local realtime minus local monotonic, read together.
        offset_ns: remote minus local realtime, ``((t2-t1)+(t3-t4))/2`` (positive: remote ahead).
        delay_ns: round trip ``(t4-t1)-(t3-t2)``.
        stratum: the server's stratum.
        ref_id: the server's reference ID as text (``127.127.1.1``, ``LOCL``...).
        server: which server answered (``HOST:PORT`` or ``sim``).
        root_delay_ns: the server's round trip to its own reference.
        root_dispersion_ns: the server's own error bound.
    """

    t1_unix_ns: int
    t2_unix_ns: int
    t3_unix_ns: int
    t4_unix_ns: int
    t_mono_ns: int
    realtime_minus_mono_ns: int
    offset_ns: int
    delay_ns: int
    stratum: int
    ref_id: str
    server: str
    root_delay_ns: int = 0
    root_dispersion_ns: int = 0

    @property
    def remote_minus_mono_ns(self) -> int:
        """Remote clock minus local ``host_mono``: what the clock model fits."""
        return self.offset_ns + self.realtime_minus_mono_ns

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Measurement:
        """The inverse of :meth:`to_dict`; unknown keys are ignored (newer writers).

        Raises:
            TimeSyncError: a required field is missing or not an integer.
        """
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                if f.default is dataclasses.MISSING:
                    raise TimeSyncError(f"clock measurement lacks {f.name!r}")
                continue
            v = data[f.name]
            want = str if f.name in ("ref_id", "server") else int
            if want is int and (isinstance(v, bool) or not isinstance(v, int)):
                raise TimeSyncError(f"clock measurement field {f.name!r} must be an integer")
            if want is str and not isinstance(v, str):
                raise TimeSyncError(f"clock measurement field {f.name!r} must be a string")
            kwargs[f.name] = v
        return cls(**kwargs)


class SntpClient:
    """Measures the offset of an NTP server's clock over a :class:`Transport`.

    Args:
        transport: moves the request and reply (:class:`~youbotloc.timesync.transport.
            UdpTransport`, or the simulated world's).
        realtime_clock: the local clock NTP compares (Unix epoch).
        mono_clock: the local clock youbotloc stamps on (``host_mono``).
        timeout_s: how long to wait for one reply.
        server: a name for the server in measurements; default the transport's ``name``.
    """

    #: a round trip this far below zero is rounding (0 is used); further is a broken server.
    max_negative_delay_ns = 1_000_000

    def __init__(self, transport: Transport, realtime_clock: Clock, mono_clock: Clock, *,
                 timeout_s: float = 0.5, server: str | None = None) -> None:
        self.transport = transport
        self.realtime_clock = realtime_clock
        self.mono_clock = mono_clock
        self.timeout_s = float(timeout_s)
        self.server = server or transport.name

    def _read_both(self) -> tuple[int, int]:
        """(realtime, monotonic) read together: the monotonic reading is the midpoint of two
        reads around the realtime one."""
        m0 = self.mono_clock.now_ns()
        r = self.realtime_clock.now_ns()
        m1 = self.mono_clock.now_ns()
        return r, (m0 + m1) // 2

    def measure(self) -> Measurement:
        """One exchange.

        Raises:
            NoReplyError: nothing came back in ``timeout_s``.
            KissOfDeathError, UnsynchronisedServerError, OriginateMismatchError,
            BadReplyError: the reply is unusable (see :func:`youbotloc.timesync.sntp.parse_reply`).
        """
        r1, m1 = self._read_both()
        request = sntp.build_request(r1)
        data = self.transport.exchange(request, self.timeout_s)
        r4, m4 = self._read_both()
        if data is None:
            raise NoReplyError(f"no NTP reply from {self.server} within {self.timeout_s:g} s")
        reply = sntp.parse_reply(data, request=request, pivot_unix_ns=r1)
        # the request carries t1 rounded to 0.23 ns; use what was sent, for exactness
        t1 = sntp.ntp_to_unix_ns(sntp.unix_ns_to_ntp(r1), r1)
        offset, delay = sntp.offset_delay(t1, reply.t2_unix_ns, reply.t3_unix_ns, r4)
        if -self.max_negative_delay_ns <= delay < 0:
            delay = 0  # clock granularity or the server's drift over its hold time
        if delay < 0:
            raise BadReplyError(f"NTP reply from {self.server} gives a negative round trip "
                                f"({delay} ns): the server's timestamps are inconsistent")
        return Measurement(
            t1_unix_ns=t1, t2_unix_ns=reply.t2_unix_ns, t3_unix_ns=reply.t3_unix_ns,
            t4_unix_ns=r4, t_mono_ns=(m1 + m4) // 2,
            realtime_minus_mono_ns=((r1 - m1) + (r4 - m4)) // 2,
            offset_ns=offset, delay_ns=delay, stratum=reply.stratum,
            ref_id=sntp.format_ref_id(reply.ref_id, reply.stratum), server=self.server,
            root_delay_ns=reply.root_delay_ns, root_dispersion_ns=reply.root_dispersion_ns)

    def burst(self, n: int = 4) -> Measurement:
        """``n`` exchanges back to back; the one with the smallest round trip is returned
        (its offset is the least disturbed by queueing). Lost or bad replies are tolerated as
        long as one sample succeeds; a kiss-o'-death stops the burst at once.

        Raises:
            ValueError: ``n < 1``.
            TimeSyncError: no exchange of the burst succeeded (the last error).
        """
        if n < 1:
            raise ValueError("burst needs at least one exchange")
        best: Measurement | None = None
        last_err: TimeSyncError | None = None
        for _ in range(n):
            try:
                m = self.measure()
            except KissOfDeathError:
                raise
            except TimeSyncError as err:
                log.debug("NTP exchange with %s failed: %s", self.server, err)
                last_err = err
                continue
            if best is None or m.delay_ns < best.delay_ns:
                best = m
        if best is None:
            assert last_err is not None
            raise last_err
        return best


def make_client(cfg: TimesyncConfig, ctx: DeviceContext) -> SntpClient | None:
    """The client for ``cfg.remote`` (``None`` for ``none``).

    For ``sim`` both local clocks are the context's clock (the simulation's virtual host clock);
    otherwise NTP compares the host realtime clock and stamps map to ``ctx.clock``.

    Raises:
        TimeSyncError: see :func:`~youbotloc.timesync.transport.make_transport`.
    """
    transport = make_transport(cfg, ctx)
    if transport is None:
        return None
    if cfg.remote.strip().lower() == "sim":
        return SntpClient(transport, ctx.clock, ctx.clock, timeout_s=cfg.timeout_s, server="sim")
    return SntpClient(transport, RealtimeClock(), ctx.clock, timeout_s=cfg.timeout_s)
