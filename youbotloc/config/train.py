"""The ``train:`` section: model architecture and training settings (``youbotloc train``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal


@dataclass(frozen=True)
class TrainConfig:
    """How ``youbotloc train`` builds and fits the pose network.

    ``architecture`` names a plugin of the registry's ``network`` kind (built-in or entry
    point: :data:`youbotloc.model.nets.ARCHITECTURES`) and ``arch_params`` its parameters,
    checked against the plugin's ``Config``. Augmentation (``augment``) is off by default; its
    strengths are ``brightness``/``contrast`` (relative) and ``shift`` / ``zoom`` (fractions of
    the image).
    ``split`` names the dataset's split: ``train`` rows fit the network, ``select`` rows pick
    the checkpoint and the hybrid's retrieval settings, ``test`` rows are never read.

    Attributes:
        architecture: the network (thesis, cnn_bn, efficientnet_lite0, hybrid; hybrid is the
            best on the simulated lab's time-block split, see docs/model.md; thesis is the
            thesis network).
        arch_params: the architecture's parameters, e.g. {"pool": "global"}.
        input_width, input_height: the network input size (by default the dataset's aspect
            is kept when no size is asked for).
        yaw_encoding: how the network outputs the heading: degrees or cos_sin.
        batch_size: frames per training step.
        epochs: the most passes over the train rows.
        learning_rate: Adam learning rate.
        weight_decay: Adam weight decay.
        patience: epochs without improvement on the select rows before stopping.
        split: the dataset's split: time_block or random.
        augment: photometric and small geometric augmentation.
        brightness, contrast: augmentation strengths (relative).
        shift, zoom: augmentation strengths (fractions of the image).
        workers: data loader worker processes.
        cache: keep decoded, resized frames in a cache file under youbotloc.files.cache_dir()
            ($YOUBOTLOC_CACHE, else $XDG_CACHE_HOME/youbotloc, else ~/.cache/youbotloc).
        amp: mixed precision on CUDA.
        freeze_backbone: compute the pretrained backbone's features once and train only the
            head (efficientnet_lite0 or a hybrid on it: minutes instead of hours on a CPU);
            false fine-tunes end to end. Augmentation does not apply to cached features.
        seed: seed of the weights' initialisation, the shuffling and the augmentation.
        device: auto, cpu or cuda.
    """

    architecture: str = "hybrid"
    arch_params: dict[str, Any] = field(default_factory=dict)
    input_width: int = field(default=336, metadata={"min": 16, "max": 4096})
    input_height: int = field(default=188, metadata={"min": 16, "max": 4096})
    yaw_encoding: Literal["degrees", "cos_sin"] = "cos_sin"
    batch_size: int = field(default=8, metadata={"min": 1, "max": 4096})
    epochs: int = field(default=30, metadata={"min": 1, "max": 10000})
    learning_rate: float = field(default=1e-3, metadata={"gt": 0.0, "max": 1.0})
    weight_decay: float = field(default=0.0, metadata={"min": 0.0, "max": 1.0})
    patience: int = field(default=3, metadata={"min": 1, "max": 1000})
    split: Literal["time_block", "random"] = "time_block"
    augment: bool = False
    brightness: float = field(default=0.25, metadata={"min": 0.0, "max": 1.0})
    contrast: float = field(default=0.25, metadata={"min": 0.0, "max": 1.0})
    shift: float = field(default=0.04, metadata={"min": 0.0, "max": 0.5})
    zoom: float = field(default=0.05, metadata={"min": 0.0, "max": 0.5})
    workers: int = field(default=0, metadata={"min": 0, "max": 64})
    cache: bool = True
    amp: bool = True
    freeze_backbone: bool = False
    seed: int = field(default=0, metadata={"min": 0, "max": 2**32 - 1})
    device: Literal["auto", "cpu", "cuda"] = "auto"
