"""The model file: weights plus the facts needed to run them, safely loadable.

A ``.pt`` model file is a ``torch.save`` of a plain dict::

    {"youbotloc_meta": "<JSON of ModelMeta>", "state_dict": {name: tensor, ...}}

It is read back with ``torch.load(weights_only=True)``, so a file cannot run code when loaded.
The metadata says which architecture to build (:mod:`youbotloc.model.nets`), the input size and
normalisation, the label units and yaw encoding, the dataset and camera it was trained from and
the library versions. ONNX exports carry the same JSON in ``metadata_props["youbotloc_meta"]``,
and the SHA-256 of the ``.pt`` file they were exported from under
``metadata_props["youbotloc_source_sha256"]``.

This module imports neither torch nor numpy at import time: the runtime reads and checks
metadata (:class:`ModelMeta`, :func:`read_meta`, :func:`read_onnx`) without torch.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from youbotloc import __version__, files
from youbotloc.clock import utc_now_iso
from youbotloc.errors import ModelError
from youbotloc.model.imagenet import IMAGENET_MEAN, IMAGENET_STD

if TYPE_CHECKING:  # pragma: no cover
    import torch.nn as nn

log = logging.getLogger(__name__)

#: How far (relative to the network input's) an image's aspect ratio may be and still count as
#: the same shape: the one bound for training (:func:`youbotloc.model.train.fit_input_size`),
#: evaluation (:func:`youbotloc.model.data.check_match`) and the runtime
#: (:meth:`ModelMeta.check_frame`, for a model that records no camera).
#:
#: Why 2 %: an image is resized to the input, so the two must have the same shape up to the
#: rounding of whole pixels. A 336x188 input fed 672x376 (ZED VGA) is exact; 1280x720 (HD720,
#: 16:9) is 0.5 % off because 189 rounds to 188; 2 % leaves room for any such rounding down to
#: inputs ~50 px high. A 16:10 camera (10 % off) or 4:3 (25 %) is another picture squeezed into
#: the input, which stretches every distance the network learnt: refused. (The runtime once
#: allowed 15 %, which let 16:10 through.) Not a user setting: it is a property of resizing,
#: not a preference; a model for another aspect is trained at it (``train --input-size``).
ASPECT_TOLERANCE = 0.02


def same_aspect(width: int, height: int, input_width: int, input_height: int) -> bool:
    """True when ``width x height`` images fit a ``input_width x input_height`` network input
    without distortion (within :data:`ASPECT_TOLERANCE` of the input's aspect ratio)."""
    model_ar = input_width / input_height
    return abs(width / height - model_ar) <= ASPECT_TOLERANCE * model_ar


FORMAT = "youbotloc-model"
VERSION = 1
META_KEY = "youbotloc_meta"
#: ONNX ``metadata_props`` key: SHA-256 (hex) of the model file the ONNX was exported from.
SOURCE_KEY = "youbotloc_source_sha256"
#: ONNX ``metadata_props`` key of a quantized model (``youbotloc export --int8``): JSON of how
#: it was quantized, calibrated and gated (:class:`Quantization`). Such a file records its
#: source under this key, never under :data:`SOURCE_KEY`: it is another model, not the export.
QUANT_KEY = "youbotloc_quantization"
STATE_KEY = "state_dict"
YAW_ENCODINGS = ("degrees", "cos_sin")
LABEL_FRAMES = ("camera", "base")
#: the units of the network outputs, the only ones the decoder reads
LABEL_UNITS = {"x": "cm", "y": "cm", "yaw": "deg"}
#: network input sizes outside this range (pixels, each side) are refused as absurd
MIN_INPUT_PX, MAX_INPUT_PX = 8, 8192


def _default_units() -> dict[str, str]:
    return dict(LABEL_UNITS)


def _format_problem(fmt: Any, version: Any) -> str | None:
    """Why ``format``/``version`` are not something this youbotloc reads, or None."""
    if fmt != FORMAT:
        return f"not a youbotloc model (format {fmt!r}, expected {FORMAT!r})"
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        return f"malformed model metadata: version {version!r} is not a positive integer"
    if version > VERSION:
        return (f"model format version {version} is newer than this youbotloc reads "
                f"({VERSION}); upgrade youbotloc")
    return None


def _finite(values: Any, n: int | None, what: str) -> None:
    if n is not None and len(values) != n:
        raise ModelError(f"malformed model metadata: {what} needs {n} values, got {len(values)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in values):
        raise ModelError(f"malformed model metadata: {what} must be finite numbers, "
                         f"got {list(values)!r}")


@dataclass(frozen=True)
class ModelMeta:
    """Everything needed to build, feed and check a trained model.

    Every instance is valid (checked in ``__post_init__``): :meth:`from_dict` only turns JSON
    types into these. Adding a field: give it a default and, if it can be wrong, a line in
    :meth:`_check`.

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

    def __post_init__(self) -> None:
        self._check()

    def _check(self) -> None:
        """Raise :class:`ModelError` naming the first field that is wrong."""
        problem = _format_problem(self.format, self.version)
        if problem:
            raise ModelError(problem)
        if not isinstance(self.architecture, str) or not self.architecture:
            raise ModelError("malformed model metadata: architecture must be a name")
        for k in ("input_width", "input_height"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ModelError(f"malformed model metadata: {k} must be an integer, got {v!r}")
        if not (MIN_INPUT_PX <= self.input_width <= MAX_INPUT_PX
                and MIN_INPUT_PX <= self.input_height <= MAX_INPUT_PX):
            raise ModelError(f"implausible input size {self.input_width}x{self.input_height} "
                             f"(each side {MIN_INPUT_PX} to {MAX_INPUT_PX} px)")
        if self.yaw_encoding not in YAW_ENCODINGS:
            raise ModelError(f"unknown yaw encoding {self.yaw_encoding!r} "
                             f"(one of {', '.join(YAW_ENCODINGS)})")
        if self.label_frame not in LABEL_FRAMES:
            raise ModelError(f"unknown label_frame {self.label_frame!r} "
                             f"(one of {', '.join(LABEL_FRAMES)})")
        _finite(self.mean, 3, "mean")
        _finite(self.std, 3, "std")
        if any(s <= 0 for s in self.std):
            raise ModelError(f"normalisation std must be positive, got {list(self.std)}")
        if self.arm_viewing_pose is not None:
            _finite(self.arm_viewing_pose, None, "arm_viewing_pose")
        if self.camera_in_base is not None:
            _finite(self.camera_in_base, 16, "camera_in_base (a 4x4 matrix)")
        for k in ("arch_params", "label_units", "camera", "train", "versions"):
            if not isinstance(getattr(self, k), dict):
                raise ModelError(f"malformed model metadata: {k} must be a mapping")
        if self.label_units != LABEL_UNITS:
            raise ModelError(f"label units {self.label_units} are not the ones this youbotloc "
                             f"decodes ({LABEL_UNITS})")
        for k in ("width", "height"):
            v = self.camera.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise ModelError(f"malformed model metadata: camera {k} must be a positive "
                                 f"integer, got {v!r}")

    @property
    def outputs(self) -> int:
        """Number of network outputs: 3 (x, y, yaw) or 4 (x, y, cos, sin)."""
        return 4 if self.yaw_encoding == "cos_sin" else 3

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) of the network input."""
        return self.input_width, self.input_height

    def check_frame(self, width: int, height: int) -> None:
        """Refuse camera frames of another size than the model was trained on (the aspect
        ratio of the input when the model does not record its camera)."""
        cw, ch = self.camera.get("width"), self.camera.get("height")
        if cw and ch and (int(cw), int(ch)) != (width, height):
            raise ModelError(
                f"the model was trained on {cw}x{ch} {self.camera.get('eye', '')} frames "
                f"(camera mode {self.camera.get('mode', '?')}) but the camera gives "
                f"{width}x{height}: configure the camera like the recording, or retrain")
        if not cw and not same_aspect(width, height, self.input_width, self.input_height):
            raise ModelError(f"camera frames {width}x{height} do not fit the model input "
                             f"{self.input_width}x{self.input_height} (aspect ratio)")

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
        """Build from a plain (JSON) dict: format and version first, then every field.

        Raises:
            ModelError: another format, a newer version, a missing or mistyped field, or a
                value :meth:`_check` refuses (non-finite, absurd, unknown encoding or frame).
        """
        if not isinstance(doc, dict):
            raise ModelError(f"{where}: not a youbotloc model (metadata is not a mapping)")
        problem = _format_problem(doc.get("format"), doc.get("version"))
        if problem:  # before the fields: a newer version may have other ones
            raise ModelError(f"{where}: {problem}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            log.warning("%s: ignoring unknown metadata keys %s", where, ", ".join(unknown))
        kw = {k: v for k, v in doc.items() if k in names}
        try:
            for k in ("input_width", "input_height"):
                if isinstance(kw[k], float) and kw[k].is_integer():
                    kw[k] = int(kw[k])
            for k in ("mean", "std", "arm_viewing_pose", "camera_in_base"):
                if kw.get(k) is not None:
                    if not isinstance(kw[k], (list, tuple)):
                        raise TypeError(f"{k} must be a list of numbers")
                    kw[k] = tuple(kw[k])
            return cls(**kw)
        except KeyError as err:
            raise ModelError(f"{where}: malformed model metadata: missing {err}") from err
        except TypeError as err:
            raise ModelError(f"{where}: malformed model metadata: {err}") from err
        except ModelError as err:
            raise ModelError(f"{where}: {err}") from err


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes: a model's identity, whatever its name or mtime."""
    try:
        return files.file_sha256(path)
    except OSError as err:
        raise ModelError(f"{path}: cannot read the model file: {err.strerror or err}") from err


@dataclass(frozen=True)
class Quantization:
    """How a quantized ONNX file was made (its :data:`QUANT_KEY` record), checked when read.

    Attributes:
        precision: ``int8``.
        format: ``qdq`` or ``qoperator``.
        record: the whole record: calibration (rows, method, the dataset's identity), the
            held-out errors of fp32 and int8, the bounds, the source model's SHA-256.
    """

    precision: str
    format: str
    record: dict[str, Any]

    @classmethod
    def from_json(cls, text: str, where: str) -> Quantization:
        try:
            doc = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as err:
            raise ModelError(f"{where}: {QUANT_KEY} is not valid JSON: {err}") from err
        if not isinstance(doc, dict) or doc.get("precision") != "int8" or \
                doc.get("format") not in ("qdq", "qoperator"):
            raise ModelError(f"{where}: {QUANT_KEY} is not an int8 record this youbotloc "
                             "reads (precision int8, format qdq or qoperator)")
        return cls(doc["precision"], doc["format"], doc)

    def describe(self) -> str:
        """One line: ``int8 qdq, calibrated on 64 train rows of dataset 0123456789ab``."""
        cal = self.record.get("calibration")
        cal = cal if isinstance(cal, dict) else {}
        ds = str(cal.get("dataset_manifest_sha256", ""))[:12] or "?"
        return (f"{self.precision} {self.format}, calibrated on {cal.get('rows', '?')} "
                f"{cal.get('role', 'train')} rows of dataset {ds}")


@dataclass(frozen=True)
class OnnxInfo:
    """What an ONNX file says about itself: its metadata and, when youbotloc exported it,
    the SHA-256 of the model file it came from (None for files exported before that, and
    for a quantized file: its source is in ``quantization``)."""

    meta: ModelMeta
    source_sha256: str | None
    quantization: Quantization | None = None


def _external_data_problem(proto: Any, path: Path) -> str | None:
    """Why the tensors' external data would be read from outside the model's folder."""
    folder = path.resolve().parent
    tensors = list(proto.graph.initializer)
    for node in proto.graph.node:  # Constant nodes carry tensors too
        tensors += [a.t for a in node.attribute if a.HasField("t")]
    for t in tensors:
        if t.data_location != 1:  # onnx.TensorProto.EXTERNAL
            continue
        loc = {e.key: e.value for e in t.external_data}.get("location", "")
        target = (folder / loc).resolve()
        if not loc or Path(loc).is_absolute() or not target.is_relative_to(folder):
            return f"tensor {t.name!r} reads external data from {loc!r}, outside {folder}"
        if not target.is_file():
            return f"tensor {t.name!r}: external data file {loc!r} is missing"
    return None


def read_onnx(path: str | Path) -> OnnxInfo:
    """Read and check an exported ``.onnx`` file's youbotloc metadata.

    The graph is parsed without its external data, and any external data it names must lie
    in the file's own folder.

    Raises:
        ModelError: missing, not ONNX, no or bad youbotloc metadata, external data elsewhere.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    try:
        import onnx
    except ImportError as err:  # pragma: no cover
        raise ModelError("reading ONNX files needs onnx: pip install 'youbotloc[onnx]'") from err
    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # onnx raises many kinds (DecodeError, ...)
        raise ModelError(f"{path}: not a readable ONNX file: {err}") from err
    problem = _external_data_problem(proto, path)
    if problem:
        raise ModelError(f"{path}: {problem}")
    props = {p.key: p.value for p in proto.metadata_props}
    if META_KEY not in props:
        raise ModelError(f"{path}: ONNX file has no {META_KEY!r} metadata "
                         "(export it with 'youbotloc export')")
    meta = ModelMeta.from_json(props[META_KEY], str(path))
    quant = Quantization.from_json(props[QUANT_KEY], str(path)) if QUANT_KEY in props else None
    return OnnxInfo(meta, props.get(SOURCE_KEY) or None, quant)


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


def save_model(path: str | Path, module: nn.Module, meta: ModelMeta) -> Path:
    """Write ``module``'s weights and ``meta`` to ``path`` atomically (tmp file + rename)."""
    import torch
    path = Path(path)
    if not meta.created or not meta.versions:
        meta = dataclasses.replace(meta, created=meta.created or utc_now_iso(),
                                   versions=meta.versions or library_versions())
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    with files.atomic_path(path) as tmp:
        torch.save({META_KEY: meta.to_json(), STATE_KEY: state}, tmp)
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
        return read_onnx(path).meta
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
