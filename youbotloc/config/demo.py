"""The ``demo:`` section: the sizes of each stage of ``youbotloc demo`` (and
``bench/accuracy.py``), with its presets."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from youbotloc.config.dataset import parse_block_pattern
from youbotloc.config.parse import check_fields
from youbotloc.errors import DatasetError

#: the demo's presets: the values each sets over the defaults (which are ``full``'s)
PRESETS: dict[str, dict[str, Any]] = {
    "full": {},
    "quick": {"record_s": 600.0, "fps": 0.5, "epochs": 4, "live_s": 4.0, "base_rate_hz": 20.0,
              "map_max_keyframes": 60},
    "accuracy": {"record_s": 3600.0, "input_width": 336, "input_height": 188, "epochs": 30,
                 "live_s": 30.0, "batch_size": 8, "camera_scale": 1.0,
                 "map_max_keyframes": 400},
}


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of each stage of the demo (``demo:``). The defaults are the demo's (``full``);
    :meth:`quick` is a one-minute smoke run (``demo --quick``) and :meth:`accuracy` the
    benchmark's larger settings (:data:`PRESETS`).

    Attributes:
        record_s: virtual seconds recorded.
        fps: the camera rate while recording: few frames per second over a long drive
            cover every place many times without a big dataset.
        input_width, input_height: the network input size.
        epochs: the most training epochs.
        live_s: virtual seconds of the live stage.
        architecture: network to train: thesis (the thesis's CNN), cnn_bn, hybrid (the best
            on the time-block split; about 2 minutes longer)...
        arch_params: the network's parameters.
        yaw_encoding: degrees or cos_sin.
        batch_size: frames per training step.
        patience: epochs without improvement on the select rows before stopping.
        learning_rate: Adam learning rate.
        augment: photometric and small geometric augmentation (none: on for every network
            but the thesis's).
        seed: simulation and training seed.
        split_pattern: the time-block split (see dataset build --split-pattern).
        base_rate_hz: the recorder's base sampling rate.
        live_fps: camera rate for the live stage (the ZED's VGA runs at up to 100 fps).
        localizer: the full localizer: stereo recording, a map, and CNN + map + fusion live
            (false: the CNN-only pipeline: no right eye, no map, live runs with fusion off
            and on).
        camera_scale: the simulated ZED renders this much smaller (1.0: 672 x 376 per eye).
        map_max_keyframes: the map's keyframe bound (map.max_keyframes): bounds map build
            time.
    """

    record_s: float = field(default=1200.0, metadata={"gt": 0.0, "max": 1e7})
    fps: float = field(default=1.25, metadata={"gt": 0.0, "max": 100.0})
    input_width: int = field(default=80, metadata={"min": 16, "max": 4096})
    input_height: int = field(default=45, metadata={"min": 16, "max": 4096})
    epochs: int = field(default=10, metadata={"min": 1, "max": 10000})
    live_s: float = field(default=15.0, metadata={"gt": 0.0, "max": 1e7})
    architecture: str = field(default="thesis", metadata={"min_len": 1})
    arch_params: dict[str, Any] = field(default_factory=dict)
    yaw_encoding: Literal["degrees", "cos_sin"] = "cos_sin"
    batch_size: int = field(default=16, metadata={"min": 1, "max": 4096})
    patience: int = field(default=3, metadata={"min": 1, "max": 1000})
    learning_rate: float = field(default=1e-3, metadata={"gt": 0.0, "max": 1.0})
    augment: bool | None = None
    seed: int = field(default=0, metadata={"min": 0, "max": 2**32 - 1})
    split_pattern: str = "train:24s,skip:2s,select:6s,skip:2s,test:14s,skip:2s"
    base_rate_hz: float = field(default=100.0, metadata={"gt": 0.0, "max": 2000.0})
    live_fps: float = field(default=15.0, metadata={"gt": 0.0, "max": 1000.0})
    localizer: bool = True
    camera_scale: float = field(default=0.5, metadata={"gt": 0.0, "max": 1.0})
    map_max_keyframes: int = field(default=300, metadata={"min": 1, "max": 10_000_000})

    def __post_init__(self) -> None:
        check_fields(self)
        try:
            parse_block_pattern(self.split_pattern)
        except DatasetError as err:
            raise ValueError(f"split_pattern: {err}") from None

    @property
    def augmenting(self) -> bool:
        """Whether training augments: ``augment``, or when it is none, any network but the
        thesis's."""
        return self.architecture != "thesis" if self.augment is None else self.augment

    @classmethod
    def preset(cls, name: str) -> DemoConfig:
        """The settings of one of :data:`PRESETS`."""
        return cls(**PRESETS[name])

    @classmethod
    def quick(cls) -> DemoConfig:
        return cls.preset("quick")

    @classmethod
    def full(cls) -> DemoConfig:
        return cls.preset("full")

    @classmethod
    def accuracy(cls) -> DemoConfig:
        return cls.preset("accuracy")
