"""The exception tree of youbotloc.

Every error a user can cause derives from :class:`YoubotlocError`; the CLI prints those as one
line and exits with code 2. Vendor exceptions are wrapped with ``raise ... from err``.
"""

from __future__ import annotations


class YoubotlocError(Exception):
    """Base of every youbotloc error that is the user's or the environment's, not a bug."""


class ConfigError(YoubotlocError, ValueError):
    """A configuration file (or value) is malformed. The message names file, line and key."""


class PluginError(YoubotlocError):
    """A plugin is unknown or cannot be loaded (missing SDK: the message names the extra)."""


class DeviceError(YoubotlocError):
    """A device misbehaved or cannot be reached."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer in time."""


class DeviceIOError(DeviceError, OSError):
    """Bytes could not be moved to or from a device, or a reply was malformed."""


class ProtocolError(DeviceIOError):
    """A reply or packet does not follow the protocol (bad checksum, wrong length, ...)."""


class DeviceStatusError(DeviceError):
    """A device answered with an error status or raised an error flag."""


class PermissionDeniedError(DeviceError, PermissionError):
    """The process lacks a permission it needs (device node, CAP_NET_RAW, ...)."""


class SafetyError(YoubotlocError):
    """A requested motion was refused before anything was sent (limits, calibration, pose guard)."""


class TimeSyncError(YoubotlocError):
    """A clock offset could not be measured (no reply, unsynchronised server, kiss-o'-death...)."""


class SessionError(YoubotlocError):
    """A recording session is missing, unfinished, corrupt, or would be overwritten."""


class DatasetError(YoubotlocError):
    """A dataset cannot be built or read."""


class ModelError(YoubotlocError):
    """A model file is corrupt, foreign, or does not match the camera or dataset."""


class UsageError(YoubotlocError):
    """A command was called with arguments that do not make sense together."""


class ImageError(DatasetError):
    """An image file cannot be used: unreadable, not an image, truncated, or larger than any
    camera's. ``reason`` is the short name it is counted under (``unreadable_image``,
    ``truncated_image``, ``image_too_large``)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
