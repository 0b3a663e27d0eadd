"""Fusing absolute pose fixes with wheel odometry: an EKF on the ``map -> odom`` correction.

Odometry is smooth and fast but drifts; the fixes are absolute but noisy, late (they are for
the frame's capture time) and sometimes wrong. Fixes come from two paths: the CNN (every
frame, a fixed covariance from the config) and the geometric map localizer (when it verifies
a frame, with its own covariance from the inliers). The filter keeps the transform
``T_map_odom = (ox, oy, otheta)`` as its state, the same thing ROS publishes on TF as
``map -> odom``:

* Between fixes the state is constant, and its covariance grows with the distance and the
  rotation the odometry reports (a random walk: ``sigma = odom_sigma_per_m`` after 1 m).
* A fix ``z`` with covariance ``R`` taken at capture time ``t_c`` is compared with
  ``T_map_odom ⊕ odom(t_c)``, where ``odom(t_c)`` is interpolated from a short odometry
  history, so a late fix corrects the right place. Fixes whose Mahalanobis distance exceeds the
  chi-square gate are rejected.
* The fused pose at any odometry sample is ``T_map_odom ⊕ odom``, with covariance
  ``H P Hᵀ``.

Every number that comes in passes one finite-number gate first: non-finite or absurd odometry
and fixes (and fix covariances that are not a covariance) are rejected and counted by reason
(:attr:`OdomFusion.odometry_rejected`, :attr:`OdomFusion.fix_rejected`), so one bad sample
never poisons the state. A state that goes non-finite anyway (a degenerate update) resets
itself, is counted in :attr:`OdomFusion.resets` and logged (a warning the first time).

Pure computation, no I/O and no clock: stamps are passed in (int ns, one clock).
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
from collections import Counter, deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from youbotloc.config.runtime import FusionConfig
from youbotloc.geometry import compose, inverse, wrap_angle
from youbotloc.types import Pose2D
from youbotloc.writers import event

log = logging.getLogger(__name__)

FixOutcome = Literal["init", "accepted", "rejected", "no_odometry", "too_old", "invalid",
                     "stale"]

#: why the filter refused a fix or an odometry sample (counted per source in the run summary)
FUSION_REJECT_REASONS = (
    "non_finite",      # NaN or inf in the pose (or its covariance)
    "absurd",          # a coordinate beyond fusion.max_abs_m
    "bad_covariance",  # the fix's covariance is not symmetric positive definite
    "gate",            # the Mahalanobis distance to the prediction is over fusion.gate_chi2
    "no_odometry",     # no odometry yet to place the fix
    "too_old",         # the capture time is older than the odometry history
    "out_of_order",    # older than a fix of the same path already fused
)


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
    """What the filter did with one fix; ``reason`` (one of :data:`FUSION_REJECT_REASONS`)
    when it was refused."""

    outcome: FixOutcome
    mahalanobis2: float = 0.0
    reason: str | None = None


def pose_problem(p: Pose2D, max_abs_m: float) -> str | None:
    """``"non_finite"`` / ``"absurd"`` for a pose that must not enter the filter, else None."""
    if not (math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.yaw)):
        return "non_finite"
    if abs(p.x) > max_abs_m or abs(p.y) > max_abs_m or abs(p.yaw) > 1e3:
        return "absurd"
    return None


def covariance_problem(cov: np.ndarray) -> str | None:
    """Why a 3x3 fix covariance cannot be used (None when it is a covariance)."""
    if cov.shape != (3, 3):
        return "bad_covariance"
    if not np.all(np.isfinite(cov)):
        return "non_finite"
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
        return "bad_covariance"
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return "bad_covariance"
    return None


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
        self._newest_fix_t: dict[str, int] = {}
        self._last_accepted: tuple[int, str] | None = None  # (capture time, source)
        self.accepted = 0
        self.rejected = 0  # fixes refused by the gate (all sources)
        self.reinits = 0
        self.resets = 0    # the state went non-finite and was dropped
        #: refused odometry samples by reason
        self.odometry_rejected: Counter[str] = Counter()
        #: refused fixes by source ("cnn", "geometric", ...) then reason
        self.fix_rejected: dict[str, Counter[str]] = {}
        #: fused (initialised or accepted) fixes by source
        self.fix_accepted: Counter[str] = Counter()

    # -- odometry ------------------------------------------------------------------------
    def add_odometry(self, t_ns: int, odom: Pose2D) -> FusedPose | None:
        """Feed one odometry pose (odom frame); returns the fused pose there, if initialised.

        A non-finite or absurd sample is refused (counted in :attr:`odometry_rejected`) and
        the estimate at the last good sample is returned.
        """
        with self._lock:
            bad = pose_problem(odom, self.config.max_abs_m)
            if bad is not None:
                self.odometry_rejected[bad] += 1
                n = sum(self.odometry_rejected.values())
                if n in (1, 10, 100) or n % 1000 == 0:
                    log.warning("odometry refused (%s; %d so far): %r", bad, n, odom,
                                extra=event("odometry_refused", reason=bad, count=n))
                return self._estimate_locked()
            if self._hist_t and t_ns <= self._hist_t[-1]:
                if t_ns < self._hist_t[-1]:
                    log.debug("odometry stamp went back (%d < %d): ignored", t_ns, self._hist_t[-1])
                return self._estimate_locked()
            if self._hist_p and self._offset is not None:
                prev = self._hist_p[-1]
                d = math.hypot(odom.x - prev.x, odom.y - prev.y)
                dth = abs(wrap_angle(odom.yaw - prev.yaw))
                s_xy, s_th = self.config.odom_sigma_per_m, self.config.odom_sigma_yaw_per_rad
                q_xy = s_xy * s_xy * d  # a product overflows to inf (** would raise)
                q_th = s_th * s_th * dth
                self._P = self._P + np.diag([q_xy, q_xy, q_th])
            self._hist_t.append(int(t_ns))
            self._hist_p.append(odom)
            horizon = t_ns - int(self.config.history_s * 1e9)
            while len(self._hist_t) > 2 and self._hist_t[1] < horizon:
                self._hist_t.popleft()
                self._hist_p.popleft()
            self._check_state_locked()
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
    def add_fix(self, t_ns: int, z: Pose2D, cov: np.ndarray | None = None, *,
                source: str = "cnn") -> FixResult:
        """Correct the filter with an absolute pose taken at ``t_ns`` (same clock as odometry).

        Args:
            t_ns: the capture time of the frame the fix is for.
            z: the absolute (map) pose.
            cov: its 3x3 covariance (m², rad²); ``None``: the config's CNN covariance.
            source: the path that produced it (counted by; out-of-order is per source).
        """
        with self._lock:
            res = self._add_fix_locked(t_ns, z, cov, source)
            if res.reason is not None:
                self.fix_rejected.setdefault(source, Counter())[res.reason] += 1
            elif res.outcome in ("init", "accepted"):
                self.fix_accepted[source] += 1
                self._newest_fix_t[source] = max(t_ns, self._newest_fix_t.get(source, t_ns))
                self._last_accepted = (t_ns, source)
            return res

    def _add_fix_locked(self, t_ns: int, z: Pose2D, cov: np.ndarray | None,
                        source: str) -> FixResult:
        bad = pose_problem(z, self.config.max_abs_m)
        if bad is None and cov is not None:
            cov = np.asarray(cov, dtype=float)
            bad = covariance_problem(cov)
        if bad is not None:
            return FixResult("invalid", reason=bad)
        R = self._R if cov is None else cov
        newest = self._newest_fix_t.get(source)
        if newest is not None and t_ns < newest:
            return FixResult("stale", reason="out_of_order")
        p = self._odom_at(t_ns)
        if p is None:
            outcome: FixOutcome = "no_odometry" if not self._hist_t else "too_old"
            return FixResult(outcome, reason=outcome)
        if self._offset is None:
            self._init_locked(z, p, R)
            return FixResult("init")
        o = self._offset
        H = _jacobian_offset(o, p)
        pred = compose(o, p)
        nu = np.array([z.x - pred.x, z.y - pred.y, wrap_angle(z.yaw - pred.yaw)])
        S = H @ self._P @ H.T + R
        try:
            Sinv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return FixResult("invalid", reason="bad_covariance")
        d2 = float(nu @ Sinv @ nu)
        horizon = int(self.config.history_s * 1e9)
        if math.isfinite(d2) and d2 > self.config.gate_chi2:
            own = self._newest_fix_t.get(source)
            state_cov = H @ self._P @ H.T
            if (own is None or abs(t_ns - own) > horizon) \
                    and float(np.trace(R)) < float(np.trace(state_cov)):
                # a more precise path arrives at a filter it does not hold: the estimate
                # rests on a less precise one (the CNN), so the newcomer wins
                log.info("a %s fix %.2f m from the estimate, more precise than it: restarting "
                         "the filter from it", source, math.hypot(nu[0], nu[1]))
                self._init_locked(z, p, R)
                self.reinits += 1
                return FixResult("init", d2)
        if not math.isfinite(d2) or d2 > self.config.gate_chi2:
            self.rejected += 1
            self._rejects_in_row += 1
            anchored = any(src != source and abs(t_ns - t) <= horizon
                           for src, t in self._newest_fix_t.items())
            if self._rejects_in_row >= self.config.reinit_after_rejects and not anchored:
                log.warning("%d fixes in a row rejected (last from %s): restarting the filter",
                            self._rejects_in_row, source,
                            extra=event("filter_restart", rejected=self._rejects_in_row,
                                        source=source))
                self._init_locked(z, p, R)
                self.reinits += 1
                return FixResult("init", d2)
            return FixResult("rejected", d2, "gate")
        K = self._P @ H.T @ Sinv
        dx = K @ nu
        self._offset = Pose2D(o.x + dx[0], o.y + dx[1], wrap_angle(o.yaw + dx[2]))
        IKH = np.eye(3) - K @ H
        self._P = IKH @ self._P @ IKH.T + K @ R @ K.T  # Joseph form
        self._rejects_in_row = 0
        self.accepted += 1
        if not self._check_state_locked():
            return FixResult("invalid", d2, "non_finite")
        return FixResult("accepted", d2)

    def _init_locked(self, z: Pose2D, p: Pose2D, R: np.ndarray) -> None:
        oth = wrap_angle(z.yaw - p.yaw)
        c, s = math.cos(oth), math.sin(oth)
        self._offset = compose(z, inverse(p))  # map -> odom: z = offset ⊕ p
        J = np.array([[1.0, 0.0, s * p.x + c * p.y],
                      [0.0, 1.0, -c * p.x + s * p.y],
                      [0.0, 0.0, 1.0]])
        self._P = J @ R @ J.T
        self._rejects_in_row = 0
        self._check_state_locked()

    def _check_state_locked(self) -> bool:
        """Drop a state that has gone non-finite (the next fix starts the filter again)."""
        o = self._offset
        if o is None:
            return True
        if (math.isfinite(o.x) and math.isfinite(o.y) and math.isfinite(o.yaw)
                and bool(np.all(np.isfinite(self._P)))):
            return True
        self.resets += 1
        if self.resets == 1:
            log.warning("the fusion state went non-finite (offset %r): reset, waiting for the "
                        "next fix", o, extra=event("filter_reset", resets=self.resets))
        else:
            log.debug("the fusion state went non-finite again (%d resets)", self.resets)
        self._offset = None
        self._P = np.zeros((3, 3))
        self._rejects_in_row = 0
        self._newest_fix_t.clear()
        self._last_accepted = None
        return False

    # -- output --------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._offset is not None

    @property
    def map_odom(self) -> Pose2D | None:
        """The current ``map -> odom`` transform, or ``None`` before the first fix."""
        return self._offset

    @property
    def last_fix(self) -> tuple[int, str] | None:
        """(capture time, source) of the newest fix the filter took, or None."""
        with self._lock:
            return self._last_accepted

    def refusals(self) -> tuple[dict[str, int], dict[str, dict[str, int]]]:
        """Copies of :attr:`odometry_rejected` and :attr:`fix_rejected` (safe to read while
        other threads feed the filter)."""
        with self._lock:
            return (dict(self.odometry_rejected),
                    {k: dict(v) for k, v in self.fix_rejected.items()})

    def newest_fix_ns(self, source: str) -> int | None:
        """Capture time of the newest fix from ``source`` the filter took (since its last
        start), or None."""
        with self._lock:
            return self._newest_fix_t.get(source)

    def estimate(self) -> FusedPose | None:
        """The fused pose at the newest odometry sample, or ``None`` before the first fix."""
        with self._lock:
            return self._estimate_locked()

    def estimate_at(self, t_ns: int) -> FusedPose | None:
        """The fused pose at ``t_ns`` (odometry interpolated there): the prior for a frame
        captured then. ``None`` before the first fix or outside the odometry history."""
        with self._lock:
            if self._offset is None:
                return None
            p = self._odom_at(t_ns)
            if p is None:
                return None
            return self._fused_locked(t_ns, p)

    def _estimate_locked(self) -> FusedPose | None:
        if self._offset is None or not self._hist_p:
            return None
        return self._fused_locked(self._hist_t[-1], self._hist_p[-1])

    def _fused_locked(self, t_ns: int, p: Pose2D) -> FusedPose:
        assert self._offset is not None
        H = _jacobian_offset(self._offset, p)
        cov = H @ self._P @ H.T
        return FusedPose(t_ns, compose(self._offset, p),
                         tuple(float(v) for v in cov.ravel()), self._offset, p)
