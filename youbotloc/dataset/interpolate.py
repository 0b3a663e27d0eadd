"""Pose interpolation at frame times: linear in position, shortest arc in yaw. Pure numpy.

Each query time falls between two label samples. It gets a pose when both neighbours exist
and are at most ``max_gap_ns`` apart; otherwise it is rejected with a reason code:

* :data:`BEFORE` / :data:`AFTER`: outside the label log;
* :data:`GAP`: the neighbouring label samples are farther apart than the tolerance.
"""

from __future__ import annotations

import numpy as np

OK = 0
BEFORE = 1
AFTER = 2
GAP = 3
REASONS = {OK: "ok", BEFORE: "before_labels", AFTER: "after_labels", GAP: "label_gap"}


def wrap_rad(a: np.ndarray | float) -> np.ndarray:
    """Angles folded into (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2 * np.pi, w)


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
    reason = np.full(tq.shape, OK, dtype=np.int8)
    ox = np.full(tq.shape, np.nan)
    oy = np.full(tq.shape, np.nan)
    oyaw = np.full(tq.shape, np.nan)
    if n == 0:
        reason[:] = BEFORE
        return ox, oy, oyaw, reason
    if n > 1 and np.any(np.diff(t) < 0):
        raise ValueError("label times must be sorted")
    # i1 = first sample with t >= tq; i0 = i1 - 1 (or the exact sample)
    i1 = np.searchsorted(t, tq, side="left")
    exact = (i1 < n) & (t[np.minimum(i1, n - 1)] == tq)
    before = (i1 == 0) & ~exact
    after = i1 >= n
    reason[before] = BEFORE
    reason[after] = AFTER
    inner = ~(before | after | exact)
    j1 = np.clip(i1, 1, n - 1)
    j0 = j1 - 1
    dt = t[j1] - t[j0]
    gap = inner & (dt > max_gap_ns)
    reason[gap] = GAP
    use = inner & ~gap
    a = np.zeros(tq.shape)
    a[use] = (tq[use] - t[j0[use]]) / dt[use].astype(np.float64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    ox[use] = x[j0[use]] + a[use] * (x[j1[use]] - x[j0[use]])
    oy[use] = y[j0[use]] + a[use] * (y[j1[use]] - y[j0[use]])
    dyaw = wrap_rad(yaw[j1[use]] - yaw[j0[use]])
    oyaw[use] = wrap_rad(yaw[j0[use]] + a[use] * dyaw)
    ie = np.minimum(i1[exact], n - 1)
    ox[exact], oy[exact], oyaw[exact] = x[ie], y[ie], wrap_rad(yaw[ie])
    return ox, oy, oyaw, reason


def label_gaps(t: np.ndarray, max_gap_ns: int) -> tuple[int, float]:
    """How many gaps in a label log exceed ``max_gap_ns``, and the longest gap (s)."""
    t = np.asarray(t, dtype=np.int64)
    if t.size < 2:
        return 0, 0.0
    d = np.diff(t)
    return int(np.sum(d > max_gap_ns)), float(d.max()) / 1e9
