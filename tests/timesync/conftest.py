"""Fixtures for the time-sync tests: chronyd processes that are always stopped."""

from __future__ import annotations

from tests.fakes.chrony import chrony_stack

__all__ = ["chrony_stack"]
