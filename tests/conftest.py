"""Shared pytest configuration."""

from __future__ import annotations

import os
import shutil

import pytest

REQUIRE_TOOLS = os.environ.get("YOUBOTLOC_REQUIRE_TOOLS") == "1"


def require_tool(name: str) -> str:
    """Path of an external tool; skip the test without it (fail in CI, where it must exist)."""
    path = shutil.which(name)
    if path is None:
        if REQUIRE_TOOLS:
            pytest.fail(f"{name} is required here (YOUBOTLOC_REQUIRE_TOOLS=1) but not installed")
        pytest.skip(f"{name} not installed")
    return path
