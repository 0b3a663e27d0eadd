"""The ``timesync:`` section: the remote clock (youBot PC) to measure and correct against."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class TimesyncConfig:
    """``remote``: ``sim`` (the simulated youBot PC), ``none`` (remote stamps are already on the
    host clock), or ``HOST[:PORT]`` of an NTP server (chrony, ntpd, or ``youbotloc shim``)."""

    remote: str = "sim"
    interval_s: float = field(default=2.0, metadata={"gt": 0.0, "max": 3600.0})
    burst: int = field(default=4, metadata={"min": 1, "max": 64})
    timeout_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 30.0})
    #: ``timesync check`` / ``doctor`` fail above this absolute offset.
    max_offset_ms: float = field(default=5.0, metadata={"gt": 0.0})
    #: offsets further than this many robust sigmas from the fit are rejected as outliers.
    outlier_sigma: float = field(default=3.0, metadata={"gt": 0.0})

    def validate(self) -> None:
        """``remote`` is ``sim``, ``none`` or ``HOST[:PORT]`` (``[V6]:PORT`` for IPv6)."""
        r = self.remote.strip()
        want = f"remote must be 'sim', 'none' or HOST[:PORT], got {self.remote!r}"
        if not r or any(c.isspace() for c in r):
            raise ValueError(want)
        if r.lower() in ("sim", "none"):
            return
        port = ""
        if r.startswith("["):
            host, sep, rest = r[1:].partition("]")
            if not sep or not host or (rest and not rest.startswith(":")):
                raise ValueError(want)
            port = rest[1:]
        elif r.count(":") == 1:
            host, port = r.split(":")
            if not host:
                raise ValueError(want)
        if port and not (port.isdigit() and 1 <= int(port) <= 65535):
            raise ValueError(f"remote: port must be 1..65535, got {port!r}")
