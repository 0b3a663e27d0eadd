"""Fixtures for the model tests: torch on two threads, and a frame cache of their own (the
tiny dataset and model are shared with the evaluate tests: ``tests/conftest.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")


@pytest.fixture(scope="session", autouse=True)
def _small_torch() -> None:
    torch.set_num_threads(2)


@pytest.fixture(scope="package", autouse=True)
def _own_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Frame caches and rescued checkpoints (youbotloc.files.cache_dir: $YOUBOTLOC_CACHE) go
    to a temporary folder while the model tests run, never the user's; undone after them, so
    other packages' tests are not moved."""
    path = tmp_path_factory.mktemp("model_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("YOUBOTLOC_CACHE", str(path))
        yield path
