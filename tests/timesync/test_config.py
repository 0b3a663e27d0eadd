"""The ``timesync:`` config section."""

from __future__ import annotations

import pytest

from youbotloc.config import loads_config
from youbotloc.errors import ConfigError


@pytest.mark.parametrize("remote", ["sim", "none", "NONE", "youbot", "10.0.0.2:11123",
                                    "[::1]:123", "::1"])
def test_remote_accepted(remote: str) -> None:
    assert loads_config(f"timesync:\n  remote: '{remote}'\n").timesync.remote == remote


@pytest.mark.parametrize(("remote", "msg"), [
    ("", "remote must be"), ("a b", "remote must be"), (":123", "remote must be"),
    ("host:0", "port must be"), ("host:x", "port must be"), ("[::1", "remote must be"),
])
def test_remote_refused_with_file_and_key(remote: str, msg: str) -> None:
    with pytest.raises(ConfigError, match=msg) as ei:
        loads_config(f"timesync:\n  remote: '{remote}'\n")
    assert "timesync" in str(ei.value)


def test_ranges() -> None:
    with pytest.raises(ConfigError, match="burst"):
        loads_config("timesync:\n  burst: 0\n")
    with pytest.raises(ConfigError, match="interval_s"):
        loads_config("timesync:\n  interval_s: 0\n")
