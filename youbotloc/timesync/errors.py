"""Errors of the time-sync subpackage; all are :class:`youbotloc.errors.TimeSyncError`."""

from __future__ import annotations

from youbotloc.errors import ProtocolError, TimeSyncError


class NoReplyError(TimeSyncError, TimeoutError):
    """The NTP server did not answer within the timeout."""


class BadReplyError(TimeSyncError, ProtocolError):
    """The reply is not a valid NTP server packet (length, mode, zero timestamps)."""


class OriginateMismatchError(BadReplyError):
    """The reply's originate timestamp is not our request's transmit timestamp (a stale or
    spoofed reply, or a reply to somebody else's request)."""


class KissOfDeathError(TimeSyncError):
    """The server sent a kiss-o'-death (stratum 0); :attr:`code` is its ASCII code (``RATE``,
    ``DENY``, ``RSTR``...)."""

    def __init__(self, code: str, message: str | None = None) -> None:
        self.code = code
        super().__init__(message or f"NTP server sent kiss-o'-death {code!r}")


class UnsynchronisedServerError(TimeSyncError):
    """The server says it is not synchronised (stratum 16 or leap indicator 3)."""
