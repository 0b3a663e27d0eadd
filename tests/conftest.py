"""Shared pytest configuration."""

from __future__ import annotations

import os
import shutil

import pytest

REQUIRE_TOOLS = os.environ.get("YOUBOTLOC_REQUIRE_TOOLS") == "1"

# Safety net: whatever test starts a DDS participant (directly, in a subprocess, or through
# doctor), discovery stays on this machine and in a domain of this run's own.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 200))


def require_tool(name: str) -> str:
    """Path of an external tool; skip the test without it (fail in CI, where it must exist)."""
    path = shutil.which(name)
    if path is None:
        if REQUIRE_TOOLS:
            pytest.fail(f"{name} is required here (YOUBOTLOC_REQUIRE_TOOLS=1) but not installed")
        pytest.skip(f"{name} not installed")
    return path
