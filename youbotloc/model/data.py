"""Training data: decoded, resized frames cached once, and batched augmentation on the device.

Frames are decoded with OpenCV in a thread pool, resized with ``INTER_AREA`` to the network
input and kept as RGB uint8 (N, H, W, 3). With ``cache`` they are also written to
the cache folder (:func:`youbotloc.files.cache_dir`) as a ``.npy`` file named after the
dataset's manifest hash and the size, and memory-mapped on the next run.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from youbotloc.dataset.format import Dataset
from youbotloc.errors import ImageError, ModelError
from youbotloc.files import atomic_path, cache_dir
from youbotloc.images import read_image
from youbotloc.model.io import ModelMeta, same_aspect
from youbotloc.model.preprocess import resize_rgb

log = logging.getLogger(__name__)


def cache_key(ds: Dataset) -> str:
    """Names a dataset's frames: its manifest, labels table, folder and the table's mtime
    (a rebuilt dataset in the same folder gets a new key)."""
    import hashlib
    h = hashlib.sha256(ds.manifest_hash.encode())
    labels = ds.root / "labels.csv"
    try:
        h.update(labels.read_bytes())
        h.update(str(labels.resolve()).encode())
        h.update(str(labels.stat().st_mtime_ns).encode())
    except OSError:
        pass
    return h.hexdigest()[:24]


def check_match(meta: ModelMeta, ds: Dataset) -> None:
    """Refuse a dataset whose camera mode/eye or image aspect differs from the model's (the
    evaluation's and the int8 calibration's one check)."""
    cam = ds.camera
    mcam = meta.camera or {}
    for key in ("mode", "eye"):
        want, have = mcam.get(key), cam.get(key)
        if want is not None and have is not None and str(want) != str(have):
            raise ModelError(f"model was trained on camera {key} {want!r}, dataset "
                             f"{ds.root} has {have!r}")
    dw, dh = ds.image_size
    if dw and dh:
        if not same_aspect(dw, dh, meta.input_width, meta.input_height):
            raise ModelError(f"model input {meta.input_width}x{meta.input_height} and dataset "
                             f"images {dw}x{dh} have different aspect ratios")
        if dw < meta.input_width or dh < meta.input_height:
            log.warning("dataset images %dx%d are smaller than the model input %dx%d: upscaled",
                        dw, dh, meta.input_width, meta.input_height)


def _decode(ds: Dataset, i: int, width: int, height: int) -> np.ndarray:
    try:
        img = read_image(ds.image_path(i))
    except ImageError as err:
        raise ImageError(err.reason, f"{err} (row {i}); rebuild the dataset from an intact "
                                     "copy or drop the frame") from err
    return resize_rgb(img, width, height)


def load_frames(ds: Dataset, width: int, height: int, *, cache: bool = True,
                threads: int = 0) -> np.ndarray:
    """Every frame of ``ds`` as RGB uint8 (N, height, width, 3), from the cache when present."""
    n = len(ds)
    path = cache_dir() / f"{cache_key(ds)}_{n}_{width}x{height}.u8.npy"
    if cache and path.is_file():
        try:
            arr = np.load(path, mmap_mode="r")
            if arr.shape == (n, height, width, 3) and arr.dtype == np.uint8:
                log.info("frames from cache %s", path)
                return arr
        except (OSError, ValueError) as err:
            log.warning("ignoring unreadable frame cache %s: %s", path, err)
    out = np.empty((n, height, width, 3), np.uint8)
    workers = threads or min(8, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=workers) as ex:
        for i, im in enumerate(ex.map(lambda j: _decode(ds, j, width, height), range(n))):
            out[i] = im
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path, fsync=False) as tmp, open(tmp, "wb") as f:  # a cache
                np.save(f, out)
        except OSError as err:
            log.warning("cannot write frame cache %s: %s", path, err)
    return out


class FrameSet:
    """Indexable (frame uint8 HWC, target float32) pairs for a torch ``DataLoader``."""

    def __init__(self, frames: np.ndarray, targets: np.ndarray, rows: np.ndarray) -> None:
        self.frames = frames
        self.targets = targets
        self.rows = np.asarray(rows, np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        r = self.rows[i]
        return np.array(self.frames[r]), self.targets[r]


def to_input(batch_u8, mean, std, augment=None):  # type: ignore[no-untyped-def]
    """(N, H, W, 3) uint8 tensor on the device -> normalised float (N, 3, H, W).

    ``augment`` (an :class:`Augment`) is applied on the 0..1 scale before normalisation.
    """
    import torch
    x = batch_u8.permute(0, 3, 1, 2).float().div_(255.0)
    if augment is not None:
        x = augment(x)
    m = torch.as_tensor(mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    s = torch.as_tensor(std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - m) / s


class Augment:
    """Photometric (brightness, contrast) and geometric (shift, zoom) jitter, batched.

    Random numbers come from a seeded ``torch.Generator`` on the CPU, so a run is repeatable.
    """

    def __init__(self, brightness: float, contrast: float, shift: float, zoom: float,
                 seed: int) -> None:
        import torch
        self.brightness, self.contrast, self.shift, self.zoom = brightness, contrast, shift, zoom
        self.gen = torch.Generator().manual_seed(seed)

    def _u(self, n: int, a: float):  # type: ignore[no-untyped-def]
        import torch
        return (torch.rand(n, generator=self.gen) * 2 - 1) * a

    def __call__(self, x):  # type: ignore[no-untyped-def]
        import torch
        import torch.nn.functional as F
        n = x.shape[0]
        c = (1 + self._u(n, self.contrast)).to(x.device).view(n, 1, 1, 1)
        b = self._u(n, self.brightness).to(x.device).view(n, 1, 1, 1)
        mean = x.mean(dim=(1, 2, 3), keepdim=True)
        x = ((x - mean) * c + mean + b * mean).clamp_(0.0, 1.0)
        if self.shift > 0 or self.zoom > 0:
            s = 1 - self._u(n, self.zoom).abs()  # zoom in only: a crop, no empty borders
            tx, ty = self._u(n, self.shift) * 2, self._u(n, self.shift) * 2
            theta = torch.zeros(n, 2, 3)
            theta[:, 0, 0], theta[:, 1, 1] = s, s
            theta[:, 0, 2], theta[:, 1, 2] = tx, ty
            grid = F.affine_grid(theta.to(x.device, x.dtype), list(x.shape), align_corners=False)
            x = F.grid_sample(x, grid, mode="bilinear", padding_mode="border",
                              align_corners=False)
        return x
