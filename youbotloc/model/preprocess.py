"""What goes into the network and what comes out, in numpy (shared by training and runtime).

``preprocess`` turns a BGR camera frame into the normalised CHW float32 array the network takes;
``decode_output`` turns network outputs (label units: cm, cm, degrees or cos/sin) into SI units
(x_m, y_m, yaw_rad in (-pi, pi]).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import cv2
import numpy as np

from youbotloc.errors import ModelError
from youbotloc.geometry import wrap_rad


class _MetaLike(Protocol):
    @property
    def input_width(self) -> int: ...
    @property
    def input_height(self) -> int: ...
    @property
    def mean(self) -> tuple[float, float, float]: ...
    @property
    def std(self) -> tuple[float, float, float]: ...
    @property
    def yaw_encoding(self) -> str: ...


def resize_rgb(image_bgr: np.ndarray, width: int, height: int) -> np.ndarray:
    """A BGR (or grey) uint8 frame resized with ``INTER_AREA`` to (height, width, 3) RGB uint8."""
    img = np.asarray(image_bgr)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ModelError(f"expected an HxWx3 BGR image, got shape {img.shape}")
    if img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.dtype != np.uint8:
        raise ModelError(f"expected a uint8 image, got {img.dtype}")
    if img.shape[1] != width or img.shape[0] != height:
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def normalise_rgb(rgb_u8: np.ndarray, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """(..., H, W, 3) RGB uint8 -> (..., 3, H, W) float32, ``(x/255 - mean) / std``."""
    x = rgb_u8.astype(np.float32) * np.float32(1.0 / 255.0)
    x -= np.asarray(mean, np.float32)
    x /= np.asarray(std, np.float32)
    return np.ascontiguousarray(np.moveaxis(x, -1, -3))


def preprocess(image_bgr: np.ndarray, meta: _MetaLike) -> np.ndarray:
    """One BGR frame -> float32 (3, H, W) for the network ``meta`` describes.

    Resized with ``cv2.INTER_AREA`` to the model's input size, BGR->RGB, scaled to 0..1 and
    normalised with the model's mean and std.
    """
    rgb = resize_rgb(image_bgr, meta.input_width, meta.input_height)
    return normalise_rgb(rgb, meta.mean, meta.std)


def preprocess_batch(images_bgr: Sequence[np.ndarray], meta: _MetaLike) -> np.ndarray:
    """Several BGR frames -> float32 (N, 3, H, W)."""
    if len(images_bgr) == 0:
        return np.zeros((0, 3, meta.input_height, meta.input_width), np.float32)
    rgb = np.stack([resize_rgb(im, meta.input_width, meta.input_height) for im in images_bgr])
    return normalise_rgb(rgb, meta.mean, meta.std)


def encode_labels(x_m: np.ndarray, y_m: np.ndarray, yaw_deg: np.ndarray,
                  yaw_encoding: str) -> np.ndarray:
    """Pose labels -> network targets (N, 3|4): x, y in cm; yaw in degrees or (cos, sin)."""
    x_cm = np.asarray(x_m, np.float64) * 100.0
    y_cm = np.asarray(y_m, np.float64) * 100.0
    yaw = np.asarray(yaw_deg, np.float64)
    if yaw_encoding == "degrees":
        cols = [x_cm, y_cm, yaw]
    elif yaw_encoding == "cos_sin":
        r = np.deg2rad(yaw)
        cols = [x_cm, y_cm, np.cos(r), np.sin(r)]
    else:
        raise ModelError(f"unknown yaw encoding {yaw_encoding!r}")
    return np.stack(cols, axis=1).astype(np.float32)


def decode_output(out: np.ndarray, meta: _MetaLike) -> np.ndarray:
    """Network outputs (N, 3|4) in label units -> (N, 3) float64 ``x_m, y_m, yaw_rad``.

    x, y: cm -> m. Yaw: degrees -> rad, or ``atan2(sin, cos)`` for the ``cos_sin`` encoding;
    folded into (-pi, pi].
    """
    o = np.asarray(out, np.float64)
    if o.ndim == 1:
        o = o[None, :]
    need = 4 if meta.yaw_encoding == "cos_sin" else 3
    if o.ndim != 2 or o.shape[1] != need:
        raise ModelError(f"expected network output of shape (N, {need}) for yaw encoding "
                         f"{meta.yaw_encoding!r}, got {o.shape}")
    res = np.empty((o.shape[0], 3), np.float64)
    res[:, 0] = o[:, 0] / 100.0
    res[:, 1] = o[:, 1] / 100.0
    if need == 4:
        res[:, 2] = np.arctan2(o[:, 3], o[:, 2])
    else:
        res[:, 2] = np.deg2rad(o[:, 2])
    res[:, 2] = wrap_rad(res[:, 2])
    return res
