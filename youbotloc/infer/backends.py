"""Model backends for the live runtime: eager torch (CPU, or CUDA with fp16) and onnxruntime
(TensorRT or CUDA provider when present, else CPU), plus the fast frame preprocessor.

A backend takes one preprocessed image ``(1, 3, H, W) float32`` and returns the raw network
output ``(1, k)``; :class:`RuntimeModel` adds the model's metadata
(:class:`~youbotloc.model.io.ModelMeta`, the one metadata type, checked when it is read),
preprocessing and decoding (:func:`~youbotloc.model.preprocess.decode_output`, the decoder
training and evaluation use) to ``(x_m, y_m, yaw_rad)``.

:func:`open_model` is the one way a model file is opened, checked and run: ``youbotloc run``
and ``youbotloc doctor`` both call it, so they cannot disagree about a file. A model is known
by the SHA-256 of its file (:attr:`RuntimeModel.sha256`): the ONNX export of a torch file is
found and reused by that hash, never by its name or mtime. Heavy libraries are imported only
when a backend is made.
"""

from __future__ import annotations

import abc
import logging
import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.errors import ModelError, PluginError
from youbotloc.files import cache_dir
from youbotloc.model.export import export_onnx
from youbotloc.model.io import ModelMeta, Quantization, file_sha256, load_model, read_onnx
from youbotloc.model.preprocess import decode_output, preprocess

log = logging.getLogger(__name__)

#: decoded positions further than this from the map origin (m) are refused as absurd: the
#: youBot works in rooms, and a network that says 1 km has failed on this frame
MAX_POSITION_M = 1000.0


class OutputRejected(ModelError):
    """The network's output for one frame is not a pose: it is dropped and counted.

    Attributes:
        reason: ``non_finite`` (NaN or inf) or ``absurd_position`` (beyond
            :data:`MAX_POSITION_M`).
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"model output rejected ({reason}): {detail}")
        self.reason = reason


class FastPreprocessor:
    """BGR uint8 frame -> normalised RGB float32 ``(3, H, W)`` into a caller's buffer.

    Resizes first (on uint8, before any conversion), then converts and normalises each
    channel in place with preallocated buffers: the work of
    :func:`youbotloc.model.preprocess.preprocess` at a fraction of its cost. The runtime checks
    it against the model package's reference on the first frame (:meth:`matches`).
    """

    def __init__(self, meta: ModelMeta) -> None:
        import cv2
        self._cv2 = cv2
        self.size = (meta.input_width, meta.input_height)
        mean = np.asarray(meta.mean, np.float32)  # on the 0..1 scale, like the reference
        std = np.asarray(meta.std, np.float32)
        self._scale = (1.0 / (255.0 * std)).astype(np.float32)
        self._bias = (-mean / std).astype(np.float32)
        self._small = np.empty((meta.input_height, meta.input_width, 3), np.uint8)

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


class Backend(abc.ABC):
    """Runs the network on one preprocessed batch.

    Attributes:
        name: ``torch`` or ``onnxruntime``.
        device: where it runs (``cpu``, ``cuda``, ``tensorrt``).
        precision: the model file's: ``fp32``, or ``int8`` for a quantized ONNX file
            (``youbotloc export --int8``), which :meth:`describe` names.
    """

    name: str = ""
    device: str = "cpu"
    precision: str = "fp32"

    @abc.abstractmethod
    def infer(self, x: np.ndarray) -> np.ndarray:
        """``(1, 3, H, W) float32`` -> ``(1, k) float32``."""

    def close(self) -> None:  # noqa: B027 - optional
        """Free the session/model."""

    def describe(self) -> str:
        """``onnxruntime on cpu``; ``onnxruntime int8 on cpu`` for a quantized model."""
        kind = self.name if self.precision == "fp32" else f"{self.name} {self.precision}"
        return f"{kind} on {self.device}"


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
            try:
                cache_dir.mkdir(parents=True, exist_ok=True)
                opts.update(trt_engine_cache_enable=True, trt_engine_cache_path=str(cache_dir))
            except OSError as err:
                log.info("no TensorRT engine cache in %s: %s", cache_dir, err)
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
        precision: ``int8`` for a quantized file (its :class:`~youbotloc.model.io.Quantization`
            record says so): it runs on onnxruntime's CPU kernels, the ones it was calibrated
            and checked with, whatever ``device`` asks.
    """

    name = "onnxruntime"

    def __init__(self, model: str | Path | bytes, device: str = "auto", fp16: bool = True,
                 threads: int = 0, cache_dir: Path | None = None,
                 precision: str = "fp32") -> None:
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise PluginError("backend onnxruntime: onnxruntime is not installed "
                              "(install it with: pip install 'youbotloc[onnx]')") from err
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        # the intra-op threads block between kernels instead of spinning: on a small CPU the
        # camera, grab and localizer threads need those cycles (bench/runtime_100fps.py)
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        if threads:
            so.intra_op_num_threads = threads
        self.precision = precision
        if precision == "int8" and device != "cpu":
            log.info("an int8 model runs on onnxruntime's CPU kernels (device %s not used)",
                     device)
            device = "cpu"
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


def _short(sha: str) -> str:
    return sha[:12] if sha else "-"


def check_network(backend: Backend, meta: ModelMeta, where: Path | str,
                  input_shape: list[Any] | None = None) -> None:
    """The network takes the input its metadata names and gives the outputs it names.

    Runs one zero image through ``backend``: a static input size other than the metadata's,
    a network that fails on that size, or an output other than ``(1, meta.outputs)`` is a
    :class:`ModelError`.
    """
    w, h = meta.input_size
    if input_shape is not None and len(input_shape) == 4 and \
            all(isinstance(s, int) for s in input_shape[2:]) and \
            (input_shape[3], input_shape[2]) != (w, h):
        raise ModelError(f"{where}: network input {input_shape[3]}x{input_shape[2]} does not "
                         f"match its metadata {w}x{h}")
    try:
        out = np.asarray(backend.infer(np.zeros((1, 3, h, w), np.float32)))
    except ModelError:
        raise
    except Exception as err:  # torch / onnxruntime raise their own untyped errors
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ModelError(f"{where}: the network does not run on the {w}x{h} input its "
                         f"metadata names: {first}") from err
    if out.shape != (1, meta.outputs):
        raise ModelError(f"{where}: network output has shape {out.shape}, its metadata "
                         f"(yaw encoding {meta.yaw_encoding!r}) needs (1, {meta.outputs})")


class RuntimeModel:
    """A loaded model ready for frames: backend + metadata + preprocessing + decoding.

    Attributes:
        meta: the model's metadata.
        path: the model file the caller named.
        sha256: SHA-256 (hex) of that file: the model's identity (logged, in STATUS and in the
            run summary); ``short_hash`` is its first 12 digits.
        run_path: the file the backend runs (the ONNX export of a torch file, or ``path``).
        quantization: how a quantized file (``export --int8``) was made, else None.
        rejected: network outputs refused so far, by :attr:`OutputRejected.reason`.
    """

    def __init__(self, backend: Backend, meta: ModelMeta, path: Path | None = None, *,
                 sha256: str = "", run_path: Path | None = None,
                 quantization: Quantization | None = None) -> None:
        self.backend = backend
        self.quantization = quantization
        self.meta = meta
        self.path = path
        self.sha256 = sha256
        self.run_path = run_path if run_path is not None else path
        self.rejected: Counter[str] = Counter()
        self.preprocessor = FastPreprocessor(meta)
        self._use_fast = True
        self._checked = False

    @property
    def facts(self) -> ModelMeta:
        """The metadata under its old name (the runtime's callers still use it)."""
        return self.meta

    @property
    def short_hash(self) -> str:
        """The first 12 hex digits of :attr:`sha256` (``-`` when not known)."""
        return _short(self.sha256)

    def describe(self) -> str:
        return f"{self.path} sha256 {self.short_hash} ({self.backend.describe()})"

    def check_preprocessing(self, image: np.ndarray) -> bool:
        """Compare the fast path with the model package's reference once; fall back to the
        reference if they differ. Returns True when the fast path is used."""
        if not self._checked:
            self._checked = True
            if not self.preprocessor.matches(lambda im: preprocess(im, self.meta), image):
                log.warning("fast preprocessing differs from the model's reference: "
                            "using the (slower) reference")
                self._use_fast = False
        return self._use_fast

    def preprocess(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if self._use_fast:
            return self.preprocessor(image, out)
        x = preprocess(image, self.meta)[None]
        if out is not None:
            out[...] = x
            return out
        return x

    def decode(self, out: np.ndarray) -> tuple[float, float, float]:
        """The network output for one frame as ``(x_m, y_m, yaw_rad)``.

        Raises:
            OutputRejected: the output is not a usable pose (counted in :attr:`rejected`):
                skip the frame and count ``err.reason``.
        """
        raw = np.asarray(out)
        if not np.isfinite(raw).all():
            self._reject("non_finite", f"network output {raw.ravel().tolist()}")
        x, y, yaw = (float(v) for v in decode_output(raw, self.meta)[0, :3])
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            self._reject("non_finite", f"x {x}, y {y}, yaw {yaw}")
        if max(abs(x), abs(y)) > MAX_POSITION_M:
            self._reject("absurd_position", f"({x:.3g}, {y:.3g}) m is beyond "
                                            f"{MAX_POSITION_M:g} m")
        return x, y, yaw

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        raise OutputRejected(reason, detail)

    def predict(self, image: np.ndarray) -> tuple[float, float, float]:
        """One frame end to end (no buffers kept): for tests and one-off use."""
        return self.decode(self.backend.infer(self.preprocess(image)))

    def close(self) -> None:
        self.backend.close()


def onnx_cache_path(sha256: str) -> Path:
    """Where the ONNX export of the torch model file with this SHA-256 is cached."""
    return cache_dir() / "onnx" / f"{sha256}.onnx"


def _exported_from(onnx_path: Path, sha256: str) -> bool:
    """True when ``onnx_path`` is a youbotloc export of the model file with ``sha256``: its
    fp32 export. A quantized file (``export --int8``) is another model, never taken for it."""
    try:
        info = read_onnx(onnx_path)
    except ModelError as err:
        log.info("%s: not used: %s", onnx_path, err)
        return False
    if info.quantization is not None:
        log.info("%s: not used as the export of the torch file: it is a quantized model "
                 "(%s); name it to run it", onnx_path, info.quantization.describe())
        return False
    return info.source_sha256 == sha256


def _onnx_for(model_path: Path, sha256: str) -> Path | None:
    """The ONNX export of this torch file's content: a ``.onnx`` beside it that records the
    same source hash, else the cached export (made now when missing). None when it cannot
    be exported (the caller falls back to torch)."""
    sibling = model_path.with_suffix(".onnx")
    if sibling.is_file():
        if _exported_from(sibling, sha256):
            return sibling
        log.info("%s was not exported from this %s (sha256 %s): not used", sibling,
                 model_path.name, _short(sha256))
    target = onnx_cache_path(sha256)
    if target.is_file() and _exported_from(target, sha256):
        return target
    try:
        export_onnx(model_path, target, overwrite=True, expect_sha256=sha256)
    except (ModelError, OSError) as err:
        log.warning("cannot export %s to ONNX (%s): using torch", model_path, err)
        return None
    return target


def _trt_cache(onnx_sha256: str) -> Path:
    """The TensorRT engine folder for exactly these ONNX bytes (onnxruntime names engines by
    the graph, not the weights, so a shared folder would serve another model's engine)."""
    return cache_dir() / "tensorrt" / onnx_sha256[:16]


def _ort_available() -> bool:
    import importlib.util
    return importlib.util.find_spec("onnxruntime") is not None


def open_model(path: str | Path, backend: str = "auto", device: str = "auto",
               fp16: bool = True, threads: int = 0) -> RuntimeModel:
    """Open, check and load a model file for the runtime (and for ``doctor``).

    The metadata is checked (:meth:`ModelMeta.from_dict`), ONNX external data must lie beside
    the file, and one zero image is run to check the input size and the output shape
    (:func:`check_network`).

    Args:
        path: a torch model file (``youbotloc train`` output) or an exported ``.onnx``.
        backend: ``torch``, ``onnxruntime`` or ``auto`` (onnxruntime when available: an
            ONNX file is used as is; a torch file runs from its ONNX export, found by the
            file's SHA-256 beside it or in :func:`youbotloc.files.cache_dir`, exported there once).
        device: ``cpu``, ``cuda`` or ``auto``.
        fp16: half precision on the GPU.
        threads: intra-op threads (0: the library default).

    Raises:
        ModelError: the file is missing, unreadable, foreign, newer, inconsistent or broken.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{p}: model file not found (train one with 'youbotloc train' "
                         "or set runtime.model)")
    is_onnx = p.suffix.lower() == ".onnx"
    if backend == "torch" and is_onnx:
        raise ModelError(f"{p}: an ONNX file needs --backend onnxruntime (or auto)")
    if backend == "onnxruntime" and not _ort_available():
        raise PluginError("backend onnxruntime: onnxruntime is not installed "
                          "(install it with: pip install 'youbotloc[onnx]')")
    sha = file_sha256(p)
    onnx_path: Path | None = p if is_onnx else None
    if not is_onnx and backend in ("auto", "onnxruntime") and _ort_available():
        onnx_path = _onnx_for(p, sha)
        if onnx_path is None and backend == "onnxruntime":
            raise ModelError(f"{p}: cannot export to ONNX for onnxruntime "
                             "(run 'youbotloc export' or use --backend torch)")
    model: RuntimeModel
    quant: Quantization | None = None
    if onnx_path is not None:
        info = read_onnx(onnx_path)
        run_sha = sha if onnx_path == p else file_sha256(onnx_path)
        quant = info.quantization
        ob = OnnxBackend(onnx_path, device, fp16, threads, cache_dir=_trt_cache(run_sha),
                         precision=quant.precision if quant is not None else "fp32")
        check_network(ob, info.meta, onnx_path, ob.input_shape())
        model = RuntimeModel(ob, info.meta, p, sha256=sha, run_path=onnx_path,
                             quantization=quant)
    else:
        loaded = load_model(p)
        tb = TorchBackend(loaded.module, device, fp16, threads)
        check_network(tb, loaded.meta, p)
        model = RuntimeModel(tb, loaded.meta, p, sha256=sha)
    loaded_p = onnx_path is None or onnx_path == p  # else the export checked against sha ran
    if loaded_p and file_sha256(p) != sha:  # the bytes hashed are the bytes loaded
        model.close()
        raise ModelError(f"{p}: the file changed while it was being loaded: start again")
    log.info("model %s sha256 %s on %s%s%s", p, sha, model.backend.describe(),
             f", from its export {onnx_path}" if onnx_path is not None and onnx_path != p else "",
             f" ({quant.describe()})" if quant is not None else "")
    return model
