"""The robot set-up file: one YAML file, parsed into typed, frozen config objects.

>>> cfg = load_config("examples/sim.yaml")
>>> cfg.base.plugin
'sim'

With no file, :func:`default_config` gives the embedded default: the simulated youBot.
Each device section names a plugin and its ``params``; the params are checked against the
plugin's own ``Config`` dataclass when the plugin is created (:mod:`youbotloc.registry`), with
the same file/line/key messages.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from youbotloc.config.arm import DEFAULT_POSES, ArmSafetyConfig, Joints5, MountConfig
from youbotloc.config.dataset import (
    DatasetBuildConfig,
    ExternalLabelsConfig,
    ImportConfig,
    SplitConfig,
)
from youbotloc.config.demo import DemoConfig
from youbotloc.config.evaluate import EvaluateConfig
from youbotloc.config.export import ExportConfig
from youbotloc.config.localize import CalibrationConfig, Gates, LocalizerConfig, MapConfig
from youbotloc.config.parse import (
    KeyPath,
    Source,
    convert,
    format_path,
    parse,
    parse_mapping,
    to_plain,
)
from youbotloc.config.recorder import RecorderConfig
from youbotloc.config.runtime import FusionConfig, PoseGuardConfig, RuntimeConfig
from youbotloc.config.shim import ShimServiceConfig
from youbotloc.config.sim import SimConfig
from youbotloc.config.timesync import TimesyncConfig
from youbotloc.config.train import TrainConfig

__all__ = [
    "ArmSafetyConfig", "CalibrationConfig", "Config", "DatasetBuildConfig", "DemoConfig",
    "EvaluateConfig", "ExportConfig", "ExternalLabelsConfig", "Gates", "ImportConfig",
    "LocalizerConfig", "MapConfig", "SplitConfig",
    "FusionConfig", "KeyPath", "MountConfig", "PluginSpec",
    "PoseGuardConfig", "RecorderConfig", "RuntimeConfig", "ShimServiceConfig", "SimConfig",
    "Source",
    "TimesyncConfig", "TrainConfig", "convert", "default_config", "format_path", "load_config",
    "parse", "parse_mapping", "to_plain", "DEFAULT_POSES", "Joints5",
]


@dataclass(frozen=True)
class PluginSpec:
    """``{plugin: NAME, params: {...}}``: which plugin serves a device, and its parameters."""

    plugin: str = field(metadata={"min_len": 1})
    params: dict[str, Any] = field(default_factory=dict)


def _default_sinks() -> list[PluginSpec]:
    return [PluginSpec(plugin="jsonl", params={"path": "-"})]


@dataclass(frozen=True)
class Config:
    """A whole robot set-up. ``source`` remembers the file for messages about plugin params."""

    name: str = "youbot"
    base: PluginSpec = field(default_factory=lambda: PluginSpec("sim"))
    arm: PluginSpec = field(default_factory=lambda: PluginSpec("sim"))
    camera: PluginSpec = field(default_factory=lambda: PluginSpec("sim"))
    sinks: list[PluginSpec] = field(default_factory=_default_sinks)
    sim: SimConfig = field(default_factory=SimConfig)
    timesync: TimesyncConfig = field(default_factory=TimesyncConfig)
    arm_poses: dict[str, Joints5] = field(default_factory=lambda: dict(DEFAULT_POSES))
    arm_safety: ArmSafetyConfig = field(default_factory=ArmSafetyConfig)
    camera_mount: MountConfig = field(default_factory=MountConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    dataset_build: DatasetBuildConfig = field(default_factory=DatasetBuildConfig)
    dataset_import: ImportConfig = field(default_factory=ImportConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    map: MapConfig = field(default_factory=MapConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    demo: DemoConfig = field(default_factory=DemoConfig)
    shim: ShimServiceConfig = field(default_factory=ShimServiceConfig)
    source: Source = field(default_factory=lambda: Source(name="<default>"), compare=False,
                           repr=False, metadata={"internal": True})
    #: settings given on the command line: (key path, flag) (:mod:`youbotloc.config.flags`)
    flag_origins: tuple[tuple[KeyPath, str], ...] = field(
        default=(), compare=False, repr=False, metadata={"internal": True})

    def validate(self) -> None:
        for name in ("viewing",):
            if name not in self.arm_poses:
                raise ValueError(f"arm_poses: a {name!r} pose is required")

    @property
    def path(self) -> Path | None:
        """The file this config was read from, if any."""
        return None if self.source.name.startswith("<") else Path(self.source.name)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for session metadata and model files): the inverse of parsing."""
        return dict(to_plain(self))


_SOURCE_FIELD = "source"


def _from_source(src: Source) -> Config:
    data = src.data
    if data is None:
        data = {}
    if isinstance(data, dict) and _SOURCE_FIELD in data:
        raise src.error((_SOURCE_FIELD,), "unknown key")
    cfg = parse(Config, data, src)
    return dataclasses.replace(cfg, source=src)


def load_config(path: str | Path | None = None) -> Config:
    """Read a set-up file; ``None`` gives :func:`default_config` (the simulated youBot)."""
    if path is None:
        return default_config()
    return _from_source(Source.from_file(path))


def loads_config(text: str, name: str = "<string>") -> Config:
    """Parse a set-up from YAML text (tests, embedded examples)."""
    return _from_source(Source.from_text(text, name))


def default_config() -> Config:
    """The embedded default: every device simulated, no hardware, no network."""
    return Config(source=Source(name="<default>"))
