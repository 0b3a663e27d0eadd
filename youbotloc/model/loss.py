"""The training loss and the errors it is judged by: the thesis's mean absolute error of
(x cm, y cm, yaw deg), or of (x cm, y cm, 57.3 cos, 57.3 sin) for ``yaw_encoding: cos_sin``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from youbotloc.geometry import position_error_m, yaw_error_deg
from youbotloc.model.io import ModelMeta
from youbotloc.model.preprocess import decode_output


def loss_weights(outputs: int) -> np.ndarray:
    """Per-output weights of the L1 loss (sum / 3): cm, cm, deg or cm, cm, cos, sin."""
    if outputs == 4:
        k = 0.5 * 180.0 / math.pi
        return np.array([1.0, 1.0, k, k], np.float32)
    return np.ones(3, np.float32)


def pose_loss(pred: Any, target: Any, weights: Any) -> Any:
    """The thesis loss: mean absolute error, summed over outputs with ``weights`` and divided
    by 3, so (x cm, y cm, yaw deg) gives the plain MAE of eq. 4.1 and cos/sin count as one yaw
    term in degree-like units. Tensors (N, k); returns a scalar tensor."""
    return ((pred - target).abs() * weights).sum(1).mean() / 3.0


def label_stats(targets: np.ndarray, outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """Output affine from training targets: x, y centred and scaled; yaw left alone."""
    off = np.zeros(outputs, np.float32)
    scale = np.ones(outputs, np.float32)
    off[:2] = targets[:, :2].mean(0)
    scale[:2] = np.maximum(targets[:, :2].std(0), 1.0)
    if outputs == 3:
        scale[2] = 90.0
    return off, scale


def select_errors(pred: np.ndarray, targets: np.ndarray, meta: ModelMeta) -> tuple[float, float]:
    """Mean position (m) and yaw (deg) errors of network outputs against label targets."""
    p = decode_output(pred, meta)
    t = decode_output(targets, meta)
    pe = position_error_m(p[:, :2], t[:, :2])
    ye = yaw_error_deg(np.rad2deg(p[:, 2]), np.rad2deg(t[:, 2]))
    return float(pe.mean()), float(ye.mean())
