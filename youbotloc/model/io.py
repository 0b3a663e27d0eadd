"""The model file: weights plus the facts needed to run them, safely loadable.

A ``.pt`` model file is a ``torch.save`` of a plain dict::

    {"youbotloc_meta": "<JSON of ModelMeta>", "state_dict": {name: tensor, ...}}

It is read back with ``torch.load(weights_only=True)``, so a file cannot run code when loaded.
The metadata says which architecture to build (:mod:`youbotloc.model.nets`), the input size and
normalisation, the label units and yaw encoding, the dataset and camera it was trained from and
the library versions. ONNX exports carry the same JSON in ``metadata_props["youbotloc_meta"]``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import logging
import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from youbotloc.errors import ModelError

if TYPE_CHECKING:  # pragma: no cover
    import torch.nn as nn

log = logging.getLogger(__name__)

FORMAT = "youbotloc-model"
VERSION = 1
META_KEY = "youbotloc_meta"
STATE_KEY = "state_dict"
YAW_ENCODINGS = ("degrees", "cos_sin")
#: mean/std of RGB on a 0..1 scale: ImageNet statistics (what pretrained backbones expect).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _default_units() -> dict[str, str]:
    return {"x": "cm", "y": "cm", "yaw": "deg"}


@dataclass(frozen=True)
class ModelMeta:
    """Everything needed to build, feed and check a trained model.

    Attributes:
        architecture: name in :data:`youbotloc.model.nets.ARCHITECTURES`.
        arch_params: the architecture's parameters (``outputs`` is 3 or 4).
        input_width, input_height: network input in pixels (images are resized to it).
        mean, std: per-channel RGB normalisation on a 0..1 scale.
        label_units: units of the network outputs, ``{"x": "cm", "y": "cm", "yaw": "deg"}``.
        yaw_encoding: ``degrees`` (one output) or ``cos_sin`` (two outputs).
        dataset_hash: SHA-256 of the training dataset's manifest.
        camera: ``{mode, eye, width, height}`` of the camera the frames came from.
        arm_viewing_pose: the 5 arm joint angles (rad) the camera was held at, or None.
        label_frame: what the labels locate: ``camera`` (the camera's planar pose, the
            thesis's TF step) or ``base`` (the base centre).
        camera_in_base: ``T_base_cam`` (4x4, row-major, 16 floats) of the training data, so
            the runtime can move camera poses back to the base; None if unknown.
        train: the training configuration and its outcome (best epoch, validation error).
        versions: library versions at training time.
        created: ISO 8601 UTC time the file was written.
    """

    architecture: str
    input_width: int
    input_height: int
    arch_params: dict[str, Any] = field(default_factory=dict)
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    label_units: dict[str, str] = field(default_factory=_default_units)
    yaw_encoding: str = "degrees"
    dataset_hash: str = ""
    camera: dict[str, Any] = field(default_factory=dict)
    arm_viewing_pose: tuple[float, ...] | None = None
    label_frame: str = "camera"
    camera_in_base: tuple[float, ...] | None = None
    train: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    created: str = ""
    format: str = FORMAT
    version: int = VERSION

    @property
    def outputs(self) -> int:
        """Number of network outputs: 3 (x, y, yaw) or 4 (x, y, cos, sin)."""
        return 4 if self.yaw_encoding == "cos_sin" else 3

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) of the network input."""
        return self.input_width, self.input_height

    def to_json(self) -> str:
        """The metadata as a JSON string (stored in model and ONNX files)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str | bytes, where: str = "<meta>") -> ModelMeta:
        """Parse and check metadata JSON; anything malformed is a :class:`ModelError`."""
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError, TypeError) as err:
            raise ModelError(f"{where}: model metadata is not valid JSON: {err}") from err
        return cls.from_dict(doc, where)

    @classmethod
    def from_dict(cls, doc: Any, where: str = "<meta>") -> ModelMeta:
        """Build from a plain dict, checking format, version and field types."""
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ModelError(f"{where}: not a youbotloc model (no {FORMAT!r} metadata)")
        if not isinstance(doc.get("version"), int) or doc["version"] > VERSION:
            raise ModelError(f"{where}: model format version {doc.get('version')!r} is newer "
                             f"than this youbotloc reads ({VERSION}); upgrade youbotloc")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            log.warning("%s: ignoring unknown metadata keys %s", where, ", ".join(unknown))
        kw = {k: v for k, v in doc.items() if k in names}
        try:
            kw["input_width"] = int(kw["input_width"])
            kw["input_height"] = int(kw["input_height"])
            kw["architecture"] = str(kw["architecture"])
            for k in ("mean", "std"):
                if k in kw:
                    kw[k] = tuple(float(v) for v in kw[k])
                    if len(kw[k]) != 3:
                        raise ValueError(f"{k} needs 3 values")
            if kw.get("arm_viewing_pose") is not None:
                kw["arm_viewing_pose"] = tuple(float(v) for v in kw["arm_viewing_pose"])
            if kw.get("camera_in_base") is not None:
                kw["camera_in_base"] = tuple(float(v) for v in kw["camera_in_base"])
                if len(kw["camera_in_base"]) != 16:
                    raise ValueError("camera_in_base needs 16 values (a 4x4 matrix)")
            if kw.get("label_frame", "camera") not in ("camera", "base"):
                raise ValueError(f"unknown label_frame {kw['label_frame']!r}")
            for k in ("arch_params", "label_units", "camera", "train", "versions"):
                if k in kw and not isinstance(kw[k], dict):
                    raise ValueError(f"{k} must be a mapping")
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"{where}: malformed model metadata: {err}") from err
        meta = cls(**kw)
        if meta.yaw_encoding not in YAW_ENCODINGS:
            raise ModelError(f"{where}: unknown yaw encoding {meta.yaw_encoding!r}")
        if meta.input_width < 8 or meta.input_height < 8:
            raise ModelError(f"{where}: implausible input size {meta.input_size}")
        if any(s <= 0 or not math.isfinite(s) for s in meta.std):
            raise ModelError(f"{where}: normalisation std must be positive")
        return meta


@dataclass
class LoadedModel:
    """A model read from a file: ``module`` (in eval mode, on the requested device) and ``meta``."""

    module: nn.Module
    meta: ModelMeta
    path: Path


def library_versions() -> dict[str, str]:
    """Versions that affect results, recorded in every model file."""
    import numpy
    import torch

    from youbotloc import __version__
    out = {"youbotloc": __version__, "torch": torch.__version__, "numpy": numpy.__version__,
           "python": platform.python_version()}
    try:
        import cv2
        out["opencv"] = cv2.__version__
    except ImportError:  # pragma: no cover
        pass
    if torch.version.cuda:
        out["cuda"] = str(torch.version.cuda)
    return out


def utc_now_iso() -> str:
    """The current UTC time as ISO 8601 (for ``created``; wall time is what users read)."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def save_model(path: str | Path, module: nn.Module, meta: ModelMeta) -> Path:
    """Write ``module``'s weights and ``meta`` to ``path`` atomically (tmp file + rename)."""
    import torch
    path = Path(path)
    if not meta.created or not meta.versions:
        meta = dataclasses.replace(meta, created=meta.created or utc_now_iso(),
                                   versions=meta.versions or library_versions())
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({META_KEY: meta.to_json(), STATE_KEY: state}, tmp)
    os.replace(tmp, path)
    return path


def _load_raw(path: Path, map_location: Any = "cpu") -> dict[str, Any]:
    import pickle
    import struct
    import zipfile

    import torch
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, EOFError, RuntimeError, zipfile.BadZipFile, ValueError,
            KeyError, AttributeError, TypeError, OSError, struct.error, IndexError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ModelError(f"{path}: not a readable youbotloc model file (corrupt, truncated or "
                         f"not a safe weights file): {first}") from err
    if not isinstance(obj, dict) or META_KEY not in obj or STATE_KEY not in obj:
        raise ModelError(f"{path}: not a youbotloc model file (no metadata)")
    if not isinstance(obj[STATE_KEY], dict):
        raise ModelError(f"{path}: not a youbotloc model file (no weights)")
    return obj


def read_meta(path: str | Path) -> ModelMeta:
    """The metadata of a ``.pt`` model file or an exported ``.onnx`` file."""
    path = Path(path)
    if path.suffix.lower() == ".onnx":
        if not path.is_file():
            raise ModelError(f"{path}: model file not found")
        try:
            import onnx
        except ImportError as err:  # pragma: no cover
            raise ModelError("reading ONNX files needs onnx: pip install 'youbotloc[onnx]'") \
                from err
        try:
            proto = onnx.load(str(path), load_external_data=False)
        except Exception as err:  # onnx raises many kinds (DecodeError, ...)
            raise ModelError(f"{path}: not a readable ONNX file: {err}") from err
        props = {p.key: p.value for p in proto.metadata_props}
        if META_KEY not in props:
            raise ModelError(f"{path}: ONNX file has no {META_KEY!r} metadata "
                             "(export it with 'youbotloc export')")
        return ModelMeta.from_json(props[META_KEY], str(path))
    obj = _load_raw(path)
    return ModelMeta.from_json(obj[META_KEY], str(path))


def load_model(path: str | Path, map_location: Any = "cpu") -> LoadedModel:
    """Build the architecture a model file names and load its weights (eval mode).

    Raises:
        ModelError: the file is missing, corrupt, truncated, foreign, or its weights do not fit
            the architecture it names.
    """
    from youbotloc.model.nets import build
    path = Path(path)
    obj = _load_raw(path, map_location)
    meta = ModelMeta.from_json(obj[META_KEY], str(path))
    params = dict(meta.arch_params)
    params["outputs"] = meta.outputs
    module = build(meta.architecture, params, meta.input_size, pretrained=False)
    try:
        module.load_state_dict(obj[STATE_KEY], strict=True)
    except (RuntimeError, KeyError, TypeError) as err:
        first = str(err).strip().splitlines()[0]
        raise ModelError(f"{path}: weights do not fit architecture "
                         f"{meta.architecture!r}: {first}") from err
    module.to(map_location).eval()
    return LoadedModel(module=module, meta=meta, path=path)
