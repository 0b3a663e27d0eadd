"""Pose interpolation at frame times: linear in position, shortest arc in yaw. Pure numpy.

Each query time falls between two label samples. It gets a pose when both neighbours exist
and are at most ``max_gap_ns`` apart; otherwise it is rejected with a reason code:

* :data:`BEFORE` / :data:`AFTER`: outside the label log;
* :data:`GAP`: the neighbouring label samples are farther apart than the tolerance.
"""

from __future__ import annotations

import numpy as np

from youbotloc.geometry import wrap_rad

OK = 0
BEFORE = 1
AFTER = 2
GAP = 3
REASONS = {OK: "ok", BEFORE: "before_labels", AFTER: "after_labels", GAP: "label_gap"}


def interpolate_poses(t_query: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray,
                      yaw: np.ndarray, *, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray, np.ndarray]:
    """Poses at ``t_query`` from samples ``(t, x, y, yaw)`` (``t`` sorted, int ns, same clock).

    Returns ``(x, y, yaw, reason)``: positions linear between the neighbours, yaw along the
    shorter arc and wrapped to (-pi, pi], ``reason`` an int array (:data:`REASONS`); rejected
    entries hold NaN. A query equal to a sample time takes that sample exactly.
    """
    tq = np.asarray(t_query, dtype=np.int64)
    t = np.asarray(t, dtype=np.int64)
    n = t.size
    if n == 0:
        nan = np.full(tq.shape, np.nan)
        return nan, nan.copy(), nan.copy(), np.full(tq.shape, BEFORE, dtype=np.int8)
    if n > 1 and np.any(t[1:] < t[:-1]):
        raise ValueError("label times must be sorted")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if n == 1:
        hit = tq == t[0]
        reason = np.where(hit, OK, np.where(tq < t[0], BEFORE, AFTER)).astype(np.int8)
        ox = np.where(hit, x[0], np.nan)
        oy = np.where(hit, y[0], np.nan)
        return ox, oy, np.where(hit, wrap_rad(yaw[0]), np.nan), reason
    # neighbours j0 < j1 with t[j0] <= tq <= t[j1] (clipped at the ends, flagged below)
    j1 = np.clip(np.searchsorted(t, tq, side="left"), 1, n - 1)
    j0 = j1 - 1
    t0, t1 = t[j0], t[j1]
    a = (tq - t0) / (t1 - t0).astype(np.float64)
    ox = x[j0] + a * (x[j1] - x[j0])
    oy = y[j0] + a * (y[j1] - y[j0])
    oyaw = wrap_rad(yaw[j0] + a * wrap_rad(yaw[j1] - yaw[j0]))
    reason = np.zeros(tq.shape, dtype=np.int8)
    reason[(t1 - t0 > max_gap_ns) & (tq != t0) & (tq != t1)] = GAP
    reason[tq < t[0]] = BEFORE
    reason[tq > t[-1]] = AFTER
    bad = reason != OK
    ox[bad] = np.nan
    oy[bad] = np.nan
    oyaw[bad] = np.nan
    return ox, oy, oyaw, reason


def label_gaps(t: np.ndarray, max_gap_ns: int) -> tuple[int, float]:
    """How many gaps in a label log exceed ``max_gap_ns``, and the longest gap (s)."""
    t = np.asarray(t, dtype=np.int64)
    if t.size < 2:
        return 0, 0.0
    d = np.diff(t)
    return int(np.sum(d > max_gap_ns)), float(d.max()) / 1e9
