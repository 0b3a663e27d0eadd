"""Helpers shared by subcommands: loading the config. (The device context is
:meth:`youbotloc.registry.DeviceContext.for_config`.)"""

from __future__ import annotations

import argparse

from youbotloc.config import Config, load_config
from youbotloc.config.flags import apply_flags


def config_from_args(args: argparse.Namespace) -> Config:
    """The config named by ``--config`` (or the embedded simulated default), with the
    ``--set`` items and the command's config-derived flags applied (flags win)."""
    return apply_flags(load_config(getattr(args, "config", None)), args)
