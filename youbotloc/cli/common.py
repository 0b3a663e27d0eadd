"""Helpers shared by subcommands: loading the config, and the one check of a numeric flag that
is not a config field. (The device context is
:meth:`youbotloc.registry.DeviceContext.for_config`.)"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable
from typing import Any

from youbotloc.config import Config, load_config
from youbotloc.config.flags import apply_flags, apply_values
from youbotloc.config.parse import KeyPath, Source, convert
from youbotloc.errors import ConfigError


def config_from_args(args: argparse.Namespace,
                     presets: Iterable[tuple[KeyPath, Any, str]] = ()) -> Config:
    """The config named by ``--config`` (or the embedded simulated default), with the
    ``--set`` items and the command's config-derived flags applied (flags win).

    Args:
        presets: ``(key path, value, flag)`` set over the file but under ``--set`` and the
            derived flags (``demo --quick``: a preset a single flag can still change).
    """
    cfg = load_config(getattr(args, "config", None))
    return apply_flags(apply_values(cfg, presets), args)


def number(kind: type[int] | type[float] = float, *, min: float | None = None,
           gt: float | None = None, max: float | None = None
           ) -> Callable[[str], Any]:
    """An argparse ``type=`` for a numeric flag that is not a config field (``--seconds``,
    ``--duration``, ``--every``...): the value is checked by the config parser's own rules
    (:func:`youbotloc.config.parse.convert`), so a flag is refused exactly as a YAML value
    would be: an integer for ``int``, a finite number for ``float`` (``nan``, ``inf`` and
    ``1e999`` refused), and within ``min`` (>=), ``gt`` (>) and ``max`` (<=).

    >>> p = argparse.ArgumentParser()
    >>> _ = p.add_argument("--seconds", type=number(float, gt=0, max=1e7))
    >>> p.parse_args(["--seconds", "2.5"]).seconds
    2.5
    """
    meta = {k: v for k, v in (("min", min), ("gt", gt), ("max", max)) if v is not None}
    what = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        raw = text.strip()
        try:
            value: float = int(raw, 10) if kind is int else float(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        try:
            return convert(kind, value, (), Source(name="-"), meta)
        except ConfigError as err:
            raise argparse.ArgumentTypeError(str(err).removeprefix("-: ")) from None

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    return parse
