"""Third-party plugins without a package: an entry point of group ``youbotloc.<kind>`` as an
installed distribution would declare it, seen by the registry and nothing else."""

from __future__ import annotations

import importlib.metadata

import pytest

from youbotloc import registry


def install(monkeypatch: pytest.MonkeyPatch, kind: str, name: str, target: str) -> None:
    """Make ``name`` a plugin of ``kind`` loaded from ``target`` (``"module:Class"``), as an
    entry point (not a built-in); several may be installed, of one kind or several."""
    ep = importlib.metadata.EntryPoint(name, target, f"youbotloc.{kind}")
    real = registry._entry_points

    def entry_points(k: str) -> dict[str, importlib.metadata.EntryPoint]:
        found = real(k)
        return {**found, name: ep} if k == kind else found

    monkeypatch.setattr(registry, "_entry_points", entry_points)
