"""The local chronyd's own view, from ``chronyc -c tracking`` / ``chronyc -c sources``.

Signs (chronyc documentation, checked live): in ``tracking``, *System time* > 0 means the system
clock is **slow** of NTP time, and *Last offset* > 0 means the local clock was **ahead**. In
``sources``, a positive sample offset means the local clock is ahead of the source: the opposite
of NTP's offset θ (remote minus local). :attr:`ChronyTracking.ntp_offset_ns` and
:attr:`ChronySource.ntp_offset_ns` convert to θ's convention, the one youbotloc prints.
"""

from __future__ import annotations

import csv
import logging
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

Runner = Callable[..., Any]


def _ns(s: str) -> int:
    return int(round(float(s) * 1e9))


@dataclass(frozen=True)
class ChronyTracking:
    """``chronyc -c tracking``: 14 fields, times converted to ns (signs as chrony's).

    Attributes:
        ref_id: reference ID, hex (``7F7F0101``).
        name: the reference's name or address.
        stratum: the local stratum.
        ref_time_unix_ns: when the last update was made.
        system_time_ns: chrony's "System time": > 0 means the system clock is slow.
        last_offset_ns: "Last offset": > 0 means the local clock was ahead at the last update.
        rms_offset_ns: long-term average offset.
        frequency_ppm: the rate the clock would be wrong uncorrected, as chronyc prints it.
        residual_freq_ppm, skew_ppm: as chronyc prints them.
        root_delay_ns, root_dispersion_ns: to the stratum-1 reference.
        update_interval_s: between the last two updates.
        leap: leap status text (``Normal``, ``Not synchronised``...).
    """

    ref_id: str
    name: str
    stratum: int
    ref_time_unix_ns: int
    system_time_ns: int
    last_offset_ns: int
    rms_offset_ns: int
    frequency_ppm: float
    residual_freq_ppm: float
    skew_ppm: float
    root_delay_ns: int
    root_dispersion_ns: int
    update_interval_s: float
    leap: str

    @property
    def ntp_offset_ns(self) -> int:
        """NTP time minus the system clock (θ's convention: positive when the system is
        behind), from *System time*."""
        return self.system_time_ns

    @property
    def synchronised(self) -> bool:
        """True when chronyd has a reference and a normal leap status."""
        return self.leap.lower() not in ("not synchronised", "unsynchronised") and \
            self.stratum < 16 and self.ref_id not in ("00000000",)

    def describe(self) -> str:
        """One line: reference, stratum, the system clock's offset."""
        sign = "slow" if self.system_time_ns > 0 else "fast"
        return (f"chrony: {self.name or self.ref_id} stratum {self.stratum}, system clock "
                f"{abs(self.system_time_ns) / 1e3:.1f} us {sign} of NTP time, last offset "
                f"{self.last_offset_ns / 1e3:+.1f} us, leap {self.leap}")


@dataclass(frozen=True)
class ChronySource:
    """One line of ``chronyc -c sources``.

    Attributes:
        mode: ``^`` server, ``=`` peer, ``#`` reference clock.
        state: ``*`` selected, ``+`` combined, ``-``, ``?``, ``x``, ``~``.
        name: address or name.
        stratum, poll, reach: as printed (reach parsed from octal).
        last_rx_s: seconds since the last sample.
        adjusted_offset_ns, measured_offset_ns: local minus source (chrony's sign).
        error_ns: the sample's error bound.
    """

    mode: str
    state: str
    name: str
    stratum: int
    poll: int
    reach: int
    last_rx_s: float
    adjusted_offset_ns: int
    measured_offset_ns: int
    error_ns: int

    @property
    def ntp_offset_ns(self) -> int:
        """Source minus local (θ's convention), from the measured offset."""
        return -self.measured_offset_ns


def parse_tracking(text: str) -> ChronyTracking:
    """Parse ``chronyc -c tracking`` output.

    Raises:
        ValueError: not 14 comma-separated fields of the expected types.
    """
    rows = [r for r in csv.reader(text.strip().splitlines()) if r]
    if not rows or len(rows[0]) != 14:
        raise ValueError(f"chronyc -c tracking: expected 14 fields, got {text.strip()!r}")
    f = rows[0]
    return ChronyTracking(
        ref_id=f[0], name=f[1], stratum=int(f[2]), ref_time_unix_ns=_ns(f[3]),
        system_time_ns=_ns(f[4]), last_offset_ns=_ns(f[5]), rms_offset_ns=_ns(f[6]),
        frequency_ppm=float(f[7]), residual_freq_ppm=float(f[8]), skew_ppm=float(f[9]),
        root_delay_ns=_ns(f[10]), root_dispersion_ns=_ns(f[11]),
        update_interval_s=float(f[12]), leap=f[13])


def parse_sources(text: str) -> list[ChronySource]:
    """Parse ``chronyc -c sources`` output (one source per line).

    Raises:
        ValueError: a line does not have the 10 expected fields.
    """
    out = []
    for f in csv.reader(text.strip().splitlines()):
        if not f:
            continue
        if len(f) != 10:
            raise ValueError(f"chronyc -c sources: expected 10 fields, got {','.join(f)!r}")
        out.append(ChronySource(
            mode=f[0], state=f[1], name=f[2], stratum=int(f[3]), poll=int(f[4]),
            reach=int(f[5], 8), last_rx_s=float(f[6]) if f[6] not in ("", "-") else -1.0,
            adjusted_offset_ns=_ns(f[7]), measured_offset_ns=_ns(f[8]), error_ns=_ns(f[9])))
    return out


def _chronyc(args: list[str], runner: Runner, chronyc: str, host: str | None,
             port: int | None, timeout_s: float) -> str | None:
    cmd = [chronyc, "-c", "-n"]
    if host is not None:
        cmd += ["-h", host]
    if port is not None:
        cmd += ["-p", str(port)]
    cmd += args
    try:
        res = runner(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    except FileNotFoundError:
        log.debug("chronyc not installed")
        return None
    except (subprocess.TimeoutExpired, OSError) as err:
        log.debug("chronyc failed: %s", err)
        return None
    if res.returncode != 0:
        log.debug("chronyc %s: exit %s: %s", " ".join(args), res.returncode,
                  (res.stderr or res.stdout or "").strip())
        return None
    return str(res.stdout)


def read_tracking(runner: Runner = subprocess.run, *, chronyc: str = "chronyc",
                  host: str | None = None, port: int | None = None,
                  timeout_s: float = 3.0) -> ChronyTracking | None:
    """The local chronyd's tracking report, or ``None`` when chronyc is not installed, chronyd
    is not running, or the output cannot be parsed.

    Args:
        runner: ``subprocess.run`` or a stand-in (tests).
        chronyc: the program.
        host, port: chronyd's command socket/address (``-h``/``-p``); default chronyc's own.
        timeout_s: for the chronyc call.
    """
    out = _chronyc(["tracking"], runner, chronyc, host, port, timeout_s)
    if out is None:
        return None
    try:
        return parse_tracking(out)
    except ValueError as err:
        log.warning("cannot parse chronyc tracking output: %s", err)
        return None


def read_sources(runner: Runner = subprocess.run, *, chronyc: str = "chronyc",
                 host: str | None = None, port: int | None = None,
                 timeout_s: float = 3.0) -> list[ChronySource] | None:
    """``chronyc -c sources``, or ``None`` as for :func:`read_tracking`."""
    out = _chronyc(["sources"], runner, chronyc, host, port, timeout_s)
    if out is None:
        return None
    try:
        return parse_sources(out)
    except ValueError as err:
        log.warning("cannot parse chronyc sources output: %s", err)
        return None
