"""Errors of the map localizer."""

from __future__ import annotations

from youbotloc.errors import YoubotlocError


class MapError(YoubotlocError):
    """A map cannot be built, read or used: corrupt, tampered, too new, or not for this data."""
