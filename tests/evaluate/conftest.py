"""Fixtures for the evaluate tests: the model tests' (torch on two threads, a frame cache of
their own); the tiny dataset and model come from ``tests/conftest.py``."""

from tests.model.conftest import _own_cache, _small_torch, torch  # noqa: F401
