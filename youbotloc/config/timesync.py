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
