"""The ``evaluate:`` section: how ``youbotloc evaluate`` scores a model on a dataset."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from youbotloc.config.parse import check_fields


@dataclass(frozen=True)
class EvaluateConfig:
    """How ``youbotloc evaluate`` runs a model on a dataset (``evaluate:``). The localizer
    that ``--map`` adds runs with the ``localizer:`` section.

    Attributes:
        split: which frames: the test rows of a split (time_block, random), all, or auto (the
            model's own split on its training dataset, else all).
        device: torch device (cpu, cuda, cuda:1...).
        batch: frames per forward pass.
        plots: write the PNG plots.
        views: with --map, write evaluation.mcap beside the report (each test frame with its
            matches, the truth, every path's pose and error; open it in Foxglove). Needs the
            viewer extra: skipped with a warning without it. Its images, trails and points
            follow runtime.viewer.
    """

    split: Literal["auto", "time_block", "random", "all"] = "auto"
    device: str = field(default="cpu", metadata={"min_len": 1})
    batch: int = field(default=64, metadata={"min": 1, "max": 4096})
    plots: bool = True
    views: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
