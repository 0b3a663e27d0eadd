"""Tests of the config package; :func:`refused` is their one way to load a bad set-up file."""

from __future__ import annotations

from pathlib import Path

import pytest

from youbotloc.config import load_config
from youbotloc.errors import ConfigError


def refused(tmp_path: Path, text: str) -> str:
    """The one-line error that loading ``text`` as the set-up file ``r.yaml`` gives."""
    f = tmp_path / "r.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    return str(err.value)
