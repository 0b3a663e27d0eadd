"""The map's and the localizer's settings: :mod:`youbotloc.config.localize` is their one home
(defaults and checks); this module reads the copy a map file keeps in its header."""

from __future__ import annotations

from typing import Any

from youbotloc.config.localize import (
    DEPTH_SOURCES,
    FALLBACK_SOURCES,
    FEATURES,
    GATE_NAMES,
    RANSAC_METHODS,
    CalibrationConfig,
    Gates,
    LocalizerConfig,
    MapConfig,
)
from youbotloc.config.parse import parse_mapping
from youbotloc.errors import ConfigError
from youbotloc.localize.errors import MapError

__all__ = ["DEPTH_SOURCES", "FALLBACK_SOURCES", "FEATURES", "GATE_NAMES", "RANSAC_METHODS",
           "CalibrationConfig", "Gates", "LocalizerConfig", "MapConfig", "map_config_from_header",
           "gates_from_header"]

#: what a map header written before a key existed was built with
_OLD_MAP_DEFAULTS = {"fast_threshold": 10, "min_fast_threshold": 10, "normalize": "none",
                     "depth_edge_px": 1}


def map_config_from_header(d: Any, where: str = "map header") -> MapConfig:
    """The :class:`MapConfig` a map was built with (its header's ``config``); keys a map
    written by an older youbotloc lacks take the values that version used."""
    if not isinstance(d, dict):
        raise MapError(f"{where}: config is not a mapping")
    kw = dict(_OLD_MAP_DEFAULTS)
    kw.update(d)
    try:
        return parse_mapping(MapConfig, kw, where)
    except ConfigError as err:
        raise MapError(f"{where}: {err}") from err


def gates_from_header(d: Any, where: str = "map header") -> Gates:
    """The calibrated :class:`Gates` a map header stores."""
    if not isinstance(d, dict):
        raise MapError(f"{where}: calibrated gates are not a mapping")
    try:
        return parse_mapping(Gates, d, where)
    except ConfigError as err:
        raise MapError(f"{where}: {err}") from err

