"""Fusing CNN pose fixes with wheel odometry: an EKF on the ``map -> odom`` correction.

Odometry is smooth and fast but drifts; the CNN's fixes are absolute but noisy, late (they are
for the frame's capture time) and sometimes wrong. The filter keeps the transform
``T_map_odom = (ox, oy, otheta)`` as its state, the same thing ROS publishes on TF as
``map -> odom``:

* Between fixes the state is constant, and its covariance grows with the distance and the
  rotation the odometry reports (a random walk: ``sigma = odom_sigma_per_m`` after 1 m).
* A fix ``z`` taken at capture time ``t_c`` is compared with ``T_map_odom ⊕ odom(t_c)``, where
  ``odom(t_c)`` is interpolated from a short odometry history, so a late fix corrects the
  right place. Fixes whose Mahalanobis distance exceeds the chi-square gate are rejected.
* The fused pose at any odometry sample is ``T_map_odom ⊕ odom``, with covariance
  ``H P Hᵀ``.

Pure computation, no I/O and no clock: stamps are passed in (int ns, one clock).
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from youbotloc.config.runtime import FusionConfig
from youbotloc.geometry import compose, wrap_angle
from youbotloc.types import Pose2D

log = logging.getLogger(__name__)

FixOutcome = Literal["init", "accepted", "rejected", "no_odometry", "too_old"]


def _jacobian_offset(o: Pose2D, p: Pose2D) -> np.ndarray:
    """d(o ⊕ p)/d o."""
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    return np.array([[1.0, 0.0, -s * p.x - c * p.y],
                     [0.0, 1.0, c * p.x - s * p.y],
                     [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class FusedPose:
    """The filter's estimate at one odometry stamp."""

    t_ns: int
    pose: Pose2D
    covariance: tuple[float, ...]  # 3x3 row-major (x, y, yaw)
    map_odom: Pose2D
    odom: Pose2D


@dataclass(frozen=True)
class FixResult:
    outcome: FixOutcome
    mahalanobis2: float = 0.0


class OdomFusion:
    """The map->odom EKF. Thread-safe: odometry and fixes may come from different threads.

    Args:
        config: the ``runtime.fusion`` section.
    """

    def __init__(self, config: FusionConfig) -> None:
        self.config = config
        self._lock = threading.Lock()
        self._hist_t: deque[int] = deque()
        self._hist_p: deque[Pose2D] = deque()
        self._offset: Pose2D | None = None
        self._P = np.zeros((3, 3))
        self._R = np.diag([config.cnn_sigma_xy_m ** 2, config.cnn_sigma_xy_m ** 2,
                           config.cnn_sigma_yaw_rad ** 2])
        self._rejects_in_row = 0
        self.accepted = 0
        self.rejected = 0
        self.reinits = 0

    # -- odometry ------------------------------------------------------------------------
    def add_odometry(self, t_ns: int, odom: Pose2D) -> FusedPose | None:
        """Feed one odometry pose (odom frame); returns the fused pose there, if initialised."""
        with self._lock:
            if self._hist_t and t_ns <= self._hist_t[-1]:
                if t_ns < self._hist_t[-1]:
                    log.debug("odometry stamp went back (%d < %d): ignored", t_ns, self._hist_t[-1])
                return self._estimate_locked()
            if self._hist_p and self._offset is not None:
                prev = self._hist_p[-1]
                d = math.hypot(odom.x - prev.x, odom.y - prev.y)
                dth = abs(wrap_angle(odom.yaw - prev.yaw))
                q_xy = self.config.odom_sigma_per_m ** 2 * d
                q_th = self.config.odom_sigma_yaw_per_rad ** 2 * dth
                self._P = self._P + np.diag([q_xy, q_xy, q_th])
            self._hist_t.append(int(t_ns))
            self._hist_p.append(odom)
            horizon = t_ns - int(self.config.history_s * 1e9)
            while len(self._hist_t) > 2 and self._hist_t[1] < horizon:
                self._hist_t.popleft()
                self._hist_p.popleft()
            return self._estimate_locked()

    def _odom_at(self, t_ns: int) -> Pose2D | None:
        ts = self._hist_t
        if not ts:
            return None
        if t_ns >= ts[-1]:
            return self._hist_p[-1]
        if t_ns < ts[0]:
            return None
        i = bisect.bisect_right(ts, t_ns)  # ts[i-1] <= t < ts[i]
        t0, t1 = ts[i - 1], ts[i]
        p0, p1 = self._hist_p[i - 1], self._hist_p[i]
        f = (t_ns - t0) / (t1 - t0)
        return Pose2D(p0.x + f * (p1.x - p0.x), p0.y + f * (p1.y - p0.y),
                      wrap_angle(p0.yaw + f * wrap_angle(p1.yaw - p0.yaw)))

    # -- fixes ---------------------------------------------------------------------------
    def add_fix(self, t_ns: int, z: Pose2D) -> FixResult:
        """Correct the filter with an absolute pose taken at ``t_ns`` (same clock as odometry)."""
        with self._lock:
            p = self._odom_at(t_ns)
            if p is None:
                return FixResult("no_odometry" if not self._hist_t else "too_old")
            if self._offset is None:
                self._init_locked(z, p)
                return FixResult("init")
            o = self._offset
            H = _jacobian_offset(o, p)
            pred = compose(o, p)
            nu = np.array([z.x - pred.x, z.y - pred.y, wrap_angle(z.yaw - pred.yaw)])
            S = H @ self._P @ H.T + self._R
            Sinv = np.linalg.inv(S)
            d2 = float(nu @ Sinv @ nu)
            if d2 > self.config.gate_chi2:
                self.rejected += 1
                self._rejects_in_row += 1
                if self._rejects_in_row >= self.config.reinit_after_rejects:
                    log.warning("%d CNN fixes in a row rejected: restarting the filter",
                                self._rejects_in_row)
                    self._init_locked(z, p)
                    self.reinits += 1
                    return FixResult("init", d2)
                return FixResult("rejected", d2)
            K = self._P @ H.T @ Sinv
            dx = K @ nu
            self._offset = Pose2D(o.x + dx[0], o.y + dx[1], wrap_angle(o.yaw + dx[2]))
            IKH = np.eye(3) - K @ H
            self._P = IKH @ self._P @ IKH.T + K @ self._R @ K.T  # Joseph form
            self._rejects_in_row = 0
            self.accepted += 1
            return FixResult("accepted", d2)

    def _init_locked(self, z: Pose2D, p: Pose2D) -> None:
        oth = wrap_angle(z.yaw - p.yaw)
        c, s = math.cos(oth), math.sin(oth)
        self._offset = Pose2D(z.x - (c * p.x - s * p.y), z.y - (s * p.x + c * p.y), oth)
        J = np.array([[1.0, 0.0, s * p.x + c * p.y],
                      [0.0, 1.0, -c * p.x + s * p.y],
                      [0.0, 0.0, 1.0]])
        self._P = J @ self._R @ J.T
        self._rejects_in_row = 0

    # -- output --------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._offset is not None

    @property
    def map_odom(self) -> Pose2D | None:
        """The current ``map -> odom`` transform, or ``None`` before the first fix."""
        return self._offset

    def estimate(self) -> FusedPose | None:
        """The fused pose at the newest odometry sample, or ``None`` before the first fix."""
        with self._lock:
            return self._estimate_locked()

    def _estimate_locked(self) -> FusedPose | None:
        if self._offset is None or not self._hist_p:
            return None
        p = self._hist_p[-1]
        H = _jacobian_offset(self._offset, p)
        cov = H @ self._P @ H.T
        return FusedPose(self._hist_t[-1], compose(self._offset, p),
                         tuple(float(v) for v in cov.ravel()), self._offset, p)
