"""Helpers shared by subcommands: loading the config, making the device context."""

from __future__ import annotations

import argparse

from youbotloc.clock import Clock
from youbotloc.config import Config, load_config
from youbotloc.registry import DeviceContext


def config_from_args(args: argparse.Namespace) -> Config:
    """The config named by ``--config``, or the embedded simulated default."""
    return load_config(getattr(args, "config", None))


def make_context(cfg: Config, clock: Clock | None = None) -> DeviceContext:
    """The CLI's context for ``cfg``: :meth:`DeviceContext.for_config`."""
    return DeviceContext.for_config(cfg, clock)
