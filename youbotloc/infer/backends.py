"""Model backends for the live runtime: eager torch (CPU, or CUDA with fp16) and onnxruntime
(TensorRT or CUDA provider when present, else CPU), plus the fast frame preprocessor.

A backend takes one preprocessed image ``(1, 3, H, W) float32`` and returns the raw network
output ``(1, k)``; :class:`RuntimeModel` adds the model's facts (:class:`ModelFacts`, read
from the model file's metadata), preprocessing and decoding to ``(x_m, y_m, yaw_rad)``.

The model file format belongs to :mod:`youbotloc.model` (``io.load_model``, ``io.read_meta``,
``preprocess.preprocess``, ``preprocess.decode_output``, ``export.export_onnx``; the ONNX file
carries the metadata as JSON under ``metadata_props["youbotloc_meta"]``). Heavy libraries are
imported only when a backend is made.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.errors import ModelError, PluginError

log = logging.getLogger(__name__)

ONNX_META_KEY = "youbotloc_meta"


def _get(meta: Any, name: str, default: Any = None) -> Any:
    if isinstance(meta, dict):
        return meta.get(name, default)
    return getattr(meta, name, default)


@dataclass(frozen=True)
class ModelFacts:
    """What the runtime needs to know about a model, whatever file it came from.

    ``raw`` is the model package's own metadata object (``ModelMeta``) or, when that package
    cannot rebuild one, the plain dict; it is what ``decode_output`` and ``preprocess`` get.
    """

    input_width: int
    input_height: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    yaw_encoding: str
    camera: dict[str, Any]
    arm_viewing_pose: tuple[float, ...] | None
    raw: Any
    label_frame: str = "camera"
    camera_in_base: tuple[float, ...] | None = None

    @classmethod
    def from_meta(cls, meta: Any) -> ModelFacts:
        try:
            w, h = int(_get(meta, "input_width")), int(_get(meta, "input_height"))
        except (TypeError, ValueError) as err:
            raise ModelError(f"model metadata has no input size: {err}") from err
        mean = tuple(float(v) for v in (_get(meta, "mean") or (0.0, 0.0, 0.0)))
        std = tuple(float(v) for v in (_get(meta, "std") or (1.0, 1.0, 1.0)))
        if len(mean) != 3 or len(std) != 3 or any(s <= 0 for s in std):
            raise ModelError(f"model metadata: bad mean/std {mean}/{std}")
        cam = _get(meta, "camera") or {}
        if dataclasses.is_dataclass(cam) and not isinstance(cam, type):
            cam = dataclasses.asdict(cam)
        elif not isinstance(cam, dict):
            cam = {k: getattr(cam, k) for k in ("mode", "eye", "width", "height")
                   if hasattr(cam, k)}
        pose = _get(meta, "arm_viewing_pose")
        t_bc = _get(meta, "camera_in_base")
        return cls(w, h, mean, std, str(_get(meta, "yaw_encoding", "degrees")), dict(cam),
                   tuple(float(v) for v in pose) if pose is not None else None, meta,
                   str(_get(meta, "label_frame", "camera") or "camera"),
                   tuple(float(v) for v in t_bc) if t_bc is not None else None)

    def check_frame(self, width: int, height: int) -> None:
        """Refuse frames the model was not trained on (size of the camera image)."""
        cw, ch = self.camera.get("width"), self.camera.get("height")
        if cw and ch and (int(cw), int(ch)) != (width, height):
            raise ModelError(
                f"the model was trained on {cw}x{ch} {self.camera.get('eye', '')} frames "
                f"(camera mode {self.camera.get('mode', '?')}) but the camera gives "
                f"{width}x{height}: configure the camera like the recording, or retrain")
        model_ar = self.input_width / self.input_height
        if not cw and abs(width / height - model_ar) / model_ar > 0.15:
            raise ModelError(f"camera frames {width}x{height} do not fit the model input "
                             f"{self.input_width}x{self.input_height} (aspect ratio)")


class FastPreprocessor:
    """BGR uint8 frame -> normalised RGB float32 ``(3, H, W)`` into a caller's buffer.

    Resizes first (on uint8, before any conversion), then converts and normalises each
    channel in place with preallocated buffers: the work of
    :func:`youbotloc.model.preprocess.preprocess` at a fraction of its cost. The runtime checks
    it against the model package's reference on the first frame (:meth:`matches`).
    """

    def __init__(self, facts: ModelFacts) -> None:
        import cv2
        self._cv2 = cv2
        self.size = (facts.input_width, facts.input_height)
        mean = np.asarray(facts.mean, np.float32)
        std = np.asarray(facts.std, np.float32)
        # mean/std given on the 0..255 scale or the 0..1 scale
        unit = 1.0 if float(mean.max()) > 1.5 else 255.0
        self._scale = (1.0 / (unit * std)).astype(np.float32)
        self._bias = (-mean / std).astype(np.float32)
        self._small = np.empty((facts.input_height, facts.input_width, 3), np.uint8)

    def new_buffer(self) -> np.ndarray:
        return np.empty((1, 3, self.size[1], self.size[0]), np.float32)

    def __call__(self, image_bgr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        cv2 = self._cv2
        if out is None:
            out = self.new_buffer()
        if image_bgr.shape[1] == self.size[0] and image_bgr.shape[0] == self.size[1]:
            small = image_bgr
        else:
            small = cv2.resize(image_bgr, self.size, dst=self._small, interpolation=cv2.INTER_AREA)
        dst = out[0]
        for c in range(3):  # RGB output from BGR input
            np.multiply(small[:, :, 2 - c], self._scale[c], out=dst[c], casting="unsafe")
            dst[c] += self._bias[c]
        return out

    def matches(self, reference: Callable[[np.ndarray], np.ndarray], image: np.ndarray,
                tol: float = 1e-3) -> bool:
        """True when this preprocessor gives the reference's result on ``image``."""
        ref = np.asarray(reference(image), np.float32)
        mine = self(image)[0]
        if ref.shape != mine.shape:
            return False
        return float(np.max(np.abs(ref - mine))) <= tol


def fallback_decode(out: np.ndarray, yaw_encoding: str) -> np.ndarray:
    """Decode ``(N, k)`` outputs when the model package is missing: x, y in centimetres
    (the thesis's units), yaw in degrees or as (cos, sin)."""
    out = np.asarray(out, np.float64)
    xy = out[:, :2] / 100.0
    if yaw_encoding == "cos_sin":
        yaw = np.arctan2(out[:, 3], out[:, 2])
    else:
        yaw = np.deg2rad(out[:, 2])
    yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
    return np.column_stack([xy, yaw])


class Backend(abc.ABC):
    """Runs the network on one preprocessed batch."""

    name: str = ""
    device: str = "cpu"

    @abc.abstractmethod
    def infer(self, x: np.ndarray) -> np.ndarray:
        """``(1, 3, H, W) float32`` -> ``(1, k) float32``."""

    def close(self) -> None:  # noqa: B027 - optional
        """Free the session/model."""

    def describe(self) -> str:
        return f"{self.name} on {self.device}"


class TorchBackend(Backend):
    """Eager torch: CPU, or CUDA (fp16 when asked) with a pinned input buffer.

    Args:
        module: the network (``nn.Module``).
        device: ``cpu``, ``cuda`` or ``auto`` (CUDA when available).
        fp16: half precision on CUDA (ignored on the CPU).
        threads: intra-op threads (0: torch's default).
    """

    name = "torch"

    def __init__(self, module: Any, device: str = "auto", fp16: bool = True,
                 threads: int = 0) -> None:
        import torch
        self._torch = torch
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        if device == "cuda" and not torch.cuda.is_available():
            raise ModelError("device cuda asked for but torch sees no CUDA device "
                             "(on the Jetson use the JetPack torch wheel)")
        if threads:
            torch.set_num_threads(threads)
        self.device = device
        self.fp16 = fp16 and device == "cuda"
        m = module.eval().to(device)
        self.module = m.half() if self.fp16 else m
        self._pinned: Any = None

    def infer(self, x: np.ndarray) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode():
            t = torch.from_numpy(x)
            if self.device != "cpu":
                if self._pinned is None or self._pinned.shape != t.shape:
                    self._pinned = torch.empty(t.shape, dtype=t.dtype).pin_memory()
                self._pinned.copy_(t)
                t = self._pinned.to(self.device, non_blocking=True)
                if self.fp16:
                    t = t.half()
            y = self.module(t)
            return y.float().cpu().numpy()


def onnx_providers(device: str, fp16: bool, cache_dir: Path | None = None) -> list[Any]:
    """The execution providers to ask for, best first, among those this onnxruntime has."""
    import onnxruntime as ort
    have = set(ort.get_available_providers())
    if device == "cpu":
        return ["CPUExecutionProvider"]
    out: list[Any] = []
    if "TensorrtExecutionProvider" in have:
        opts: dict[str, Any] = {"trt_fp16_enable": bool(fp16)}
        if cache_dir is not None:
            opts.update(trt_engine_cache_enable=True, trt_engine_cache_path=str(cache_dir))
        out.append(("TensorrtExecutionProvider", opts))
    if "CUDAExecutionProvider" in have:
        out.append("CUDAExecutionProvider")
    if device == "cuda" and not out:
        raise ModelError("device cuda asked for but onnxruntime has no CUDA or TensorRT "
                         "provider (install onnxruntime-gpu, on the Jetson the JetPack wheel)")
    out.append("CPUExecutionProvider")
    return out


class OnnxBackend(Backend):
    """onnxruntime session on an ONNX file (or its bytes).

    Args:
        model: path of the ``.onnx`` file, or its bytes.
        device: ``cpu``, ``cuda`` or ``auto`` (TensorRT, then CUDA, when present).
        fp16: TensorRT fp16.
        threads: intra-op threads (0: onnxruntime's default).
    """

    name = "onnxruntime"

    def __init__(self, model: str | Path | bytes, device: str = "auto", fp16: bool = True,
                 threads: int = 0, cache_dir: Path | None = None) -> None:
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise PluginError("backend onnxruntime: onnxruntime is not installed "
                              "(install it with: pip install 'youbotloc[onnx]')") from err
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        if threads:
            so.intra_op_num_threads = threads
        providers = onnx_providers(device, fp16, cache_dir)
        src = model if isinstance(model, bytes) else str(model)
        try:
            self.session = ort.InferenceSession(src, so, providers=providers)
        except Exception as err:  # onnxruntime raises its own untyped errors
            raise ModelError(f"onnxruntime cannot load the model: {err}") from err
        used = self.session.get_providers()
        self.device = "cpu" if used[0] == "CPUExecutionProvider" else used[0].replace(
            "ExecutionProvider", "").lower()
        self._in = self.session.get_inputs()[0].name
        self._out = [self.session.get_outputs()[0].name]

    def input_shape(self) -> list[Any]:
        return list(self.session.get_inputs()[0].shape)

    def infer(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.session.run(self._out, {self._in: x})[0], np.float32)


def read_onnx_meta(path: Path) -> dict[str, Any]:
    """The youbotloc metadata stored in an ONNX file."""
    import onnx
    try:
        m = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # protobuf errors
        raise ModelError(f"{path}: not an ONNX model: {err}") from err
    for prop in m.metadata_props:
        if prop.key == ONNX_META_KEY:
            try:
                data = json.loads(prop.value)
            except ValueError as err:
                raise ModelError(f"{path}: bad {ONNX_META_KEY} metadata: {err}") from err
            if not isinstance(data, dict):
                raise ModelError(f"{path}: bad {ONNX_META_KEY} metadata")
            return data
    raise ModelError(f"{path}: no {ONNX_META_KEY} metadata: export it with 'youbotloc export'")


def _model_pkg(name: str) -> Any:
    try:
        return importlib.import_module(f"youbotloc.model.{name}")
    except ModuleNotFoundError as err:
        if err.name and err.name.startswith("youbotloc.model"):
            return None
        raise


def _meta_from_dict(data: dict[str, Any]) -> Any:
    io = _model_pkg("io")
    cls = getattr(io, "ModelMeta", None) if io is not None else None
    for make in (getattr(cls, "from_dict", None), cls):
        if make is None:
            continue
        try:
            return make(data) if make is not cls else cls(**data)
        except Exception:  # try the next way to rebuild it
            continue
    return data


class RuntimeModel:
    """A loaded model ready for frames: backend + facts + preprocessing + decoding."""

    def __init__(self, backend: Backend, facts: ModelFacts, path: Path | None = None) -> None:
        self.backend = backend
        self.facts = facts
        self.path = path
        self.preprocessor = FastPreprocessor(facts)
        pre = _model_pkg("preprocess")
        self._ref_pre = getattr(pre, "preprocess", None) if pre is not None else None
        self._ref_decode = getattr(pre, "decode_output", None) if pre is not None else None
        self._use_fast = True
        self._checked = False

    def check_preprocessing(self, image: np.ndarray) -> bool:
        """Compare the fast path with the model package's reference once; fall back to the
        reference if they differ. Returns True when the fast path is used."""
        if not self._checked:
            self._checked = True
            ref = self._ref_pre
            if ref is not None:
                raw = self.facts.raw
                try:
                    ok = self.preprocessor.matches(lambda im: ref(im, raw), image)
                except Exception as err:  # reference needs a real ModelMeta
                    log.debug("reference preprocess unusable here: %s", err)
                    ok = True
                if not ok:
                    log.warning("fast preprocessing differs from the model's reference: "
                                "using the (slower) reference")
                    self._use_fast = False
        return self._use_fast

    def preprocess(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if self._use_fast:
            return self.preprocessor(image, out)
        assert self._ref_pre is not None
        x = np.asarray(self._ref_pre(image, self.facts.raw), np.float32)[None]
        if out is not None:
            out[...] = x
            return out
        return x

    def decode(self, out: np.ndarray) -> tuple[float, float, float]:
        if self._ref_decode is not None and not isinstance(self.facts.raw, dict):
            res = np.asarray(self._ref_decode(out, self.facts.raw))
        else:
            res = fallback_decode(out, self.facts.yaw_encoding)
        x, y, yaw = (float(v) for v in res[0, :3])
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ModelError("the model produced a non-finite pose")
        return x, y, yaw

    def predict(self, image: np.ndarray) -> tuple[float, float, float]:
        """One frame end to end (no buffers kept): for tests and one-off use."""
        return self.decode(self.backend.infer(self.preprocess(image)))

    def close(self) -> None:
        self.backend.close()


def cache_dir() -> Path:
    """Where exported ONNX files and TensorRT engines go when not beside the model:
    ``$XDG_CACHE_HOME/youbotloc`` (the service sets it to ``/var/cache/youbotloc``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "youbotloc"


def _writable_dir(d: Path) -> bool:
    return d.is_dir() and os.access(d, os.W_OK)


def _onnx_sibling(model_path: Path) -> Path | None:
    """An up-to-date ``.onnx`` beside a torch model file, exported on demand."""
    onnx_path = model_path.with_suffix(".onnx")
    if onnx_path.exists() and onnx_path.stat().st_mtime >= model_path.stat().st_mtime:
        return onnx_path
    export = _model_pkg("export")
    fn = getattr(export, "export_onnx", None) if export is not None else None
    if fn is None:
        return None
    for target in (onnx_path, cache_dir() / onnx_path.name):
        try:
            if target.exists() and target.stat().st_mtime >= model_path.stat().st_mtime:
                return target
            target.parent.mkdir(parents=True, exist_ok=True)
            fn(model_path, target, overwrite=True)  # missing or older than the model
            log.info("exported %s for onnxruntime", target)
            return target
        except Exception as err:  # try the next place, then fall back to torch
            log.debug("export to %s failed: %s", target, err)
    return None


def _ort_available() -> bool:
    import importlib.util
    return importlib.util.find_spec("onnxruntime") is not None


def open_model(path: str | Path, backend: str = "auto", device: str = "auto",
               fp16: bool = True, threads: int = 0) -> RuntimeModel:
    """Load a model file for the runtime.

    Args:
        path: a torch model file (``youbotloc train`` output) or an exported ``.onnx``.
        backend: ``torch``, ``onnxruntime`` or ``auto`` (onnxruntime when available: an
            ONNX file is used as is, a torch file is exported beside itself once).
        device: ``cpu``, ``cuda`` or ``auto``.
        fp16: half precision on the GPU.
        threads: intra-op threads (0: the library default).
    """
    p = Path(path)
    if not p.exists():
        raise ModelError(f"{p}: model file not found (train one with 'youbotloc train' "
                         "or set runtime.model)")
    is_onnx = p.suffix.lower() == ".onnx"
    if backend == "torch" and is_onnx:
        raise ModelError(f"{p}: an ONNX file needs --backend onnxruntime (or auto)")
    onnx_path: Path | None = p if is_onnx else None
    if not is_onnx and backend in ("auto", "onnxruntime") and _ort_available():
        onnx_path = _onnx_sibling(p)
        if onnx_path is None and backend == "onnxruntime":
            raise ModelError(f"{p}: cannot export to ONNX for onnxruntime "
                             "(run 'youbotloc export' or use --backend torch)")
    if backend == "onnxruntime" and not _ort_available():
        raise PluginError("backend onnxruntime: onnxruntime is not installed "
                          "(install it with: pip install 'youbotloc[onnx]')")
    if onnx_path is not None:
        meta_dict = read_onnx_meta(onnx_path)
        facts = ModelFacts.from_meta(_meta_from_dict(meta_dict))
        trt_cache = onnx_path.parent if _writable_dir(onnx_path.parent) else cache_dir()
        ob = OnnxBackend(onnx_path, device, fp16, threads, cache_dir=trt_cache)
        shape = ob.input_shape()
        if len(shape) == 4 and all(isinstance(s, int) for s in shape[2:]) and \
                (shape[3], shape[2]) != (facts.input_width, facts.input_height):
            raise ModelError(f"{onnx_path}: network input {shape[3]}x{shape[2]} does not match "
                             f"its metadata {facts.input_width}x{facts.input_height}")
        return RuntimeModel(ob, facts, p)
    io = _model_pkg("io")
    if io is None or not hasattr(io, "load_model"):
        raise ModelError("the torch backend needs youbotloc.model.io, which is missing")
    loaded = io.load_model(p)
    facts = ModelFacts.from_meta(loaded.meta)
    return RuntimeModel(TorchBackend(loaded.module, device, fp16, threads), facts, p)
