"""The ``shim:`` section: how ``youbotloc shim`` (on the youBot PC) guards its link."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ShimServiceConfig:
    """``key``: the pre-shared key file made by ``youbotloc shim keygen`` (mode 0600), the
    same file the Jetson's ``shim`` base/arm params name; empty: no key, which allows no
    commands. ``--key`` on the command line overrides it."""

    key: str = ""
    #: subscriber slots (a new client takes the slot of one silent for 1 s, else is refused)
    max_subscribers: int = field(default=8, metadata={"min": 1, "max": 64})
