"""Checks that ``youbotloc doctor`` runs: each says what is wrong and how to fix it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Status = Literal["ok", "warn", "fail", "skip"]


@dataclass(frozen=True)
class Check:
    """One check's outcome. ``fix`` tells the user what to do when it is not ``ok``."""

    name: str
    status: Status
    detail: str = ""
    fix: str = ""
