"""Local features (spread over the image by grid bucketing), matching, and the global
descriptor used for retrieval."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from youbotloc.localize.errors import MapError

#: (width, height) of the retrieval thumbnails, and the query window's width in columns
THUMB = (40, 24)
WINDOW = 26


class Extractor:
    """Detects ``n`` keypoints spread over a ``grid`` and describes them.

    ORB detects three times too many corners with the FAST threshold ``fast[0]``; in every
    grid cell where that finds fewer than the cell's share of ``n``, the corners of a second
    detection at ``fast[1]`` replace them (ORB-SLAM2's iniThFAST / minThFAST), so texture-poor
    parts of the view still get features. It then keeps the strongest per cell (as ORB-SLAM2
    buckets them), fills what is left of the budget with the strongest elsewhere, and computes
    descriptors for the kept ones only. ``normalize`` first brings the grey levels to a common
    exposure, so that an exposure change between the map and the query moves no FAST
    threshold: ``mean`` scales the image to a mean of 128 (:func:`mean_gain`), ``stretch`` maps
    its 1st to 99th percentile onto 0..255 (:func:`stretch`).
    """

    def __init__(self, kind: str, n: int, grid: tuple[int, int] = (8, 5),
                 fast: tuple[int, int] = (20, 7), normalize: str = "none") -> None:
        if normalize not in ("none", "stretch", "mean"):
            raise MapError(f"unknown grey-level normalisation {normalize!r}")
        self.normalize = normalize
        self.kind, self.n, self.grid = kind, int(n), grid
        self.fast = (int(fast[0]), int(fast[1]))
        self._det: Any
        self._low: Any = None
        if kind == "orb":
            self._det = cv2.ORB_create(  # type: ignore[attr-defined]
                nfeatures=3 * self.n, fastThreshold=self.fast[0], edgeThreshold=19,
                patchSize=19)
            if self.fast[1] < self.fast[0]:
                self._low = cv2.ORB_create(  # type: ignore[attr-defined]
                    nfeatures=3 * self.n, fastThreshold=self.fast[1], edgeThreshold=19,
                    patchSize=19)
            self.norm = cv2.NORM_HAMMING
        elif kind == "sift":
            self._det = cv2.SIFT_create(nfeatures=3 * self.n)  # type: ignore[attr-defined]
            self.norm = cv2.NORM_L2
        elif kind == "akaze":
            if not hasattr(cv2, "AKAZE_create"):
                raise MapError("features akaze: this OpenCV build has no AKAZE (use orb or sift)")
            self._det = cv2.AKAZE_create()
            self.norm = cv2.NORM_HAMMING
        else:
            raise MapError(f"unknown feature kind {kind!r}")

    def __call__(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(xy float32 (N, 2), descriptors (N, D))`` of one grey image."""
        if self.normalize == "stretch":
            gray = stretch(gray)
        elif self.normalize == "mean":
            gray = mean_gain(gray)
        kps = self._det.detect(gray, None)
        if self._low is not None:
            kps = self._fill_weak_cells(gray, kps)
        kps = bucket(kps, gray.shape[1], gray.shape[0], self.n, self.grid)
        if not kps:
            return np.zeros((0, 2), np.float32), self.empty_descriptors()
        kps, desc = self._det.compute(gray, kps)
        if desc is None or not kps:
            return np.zeros((0, 2), np.float32), self.empty_descriptors()
        xy = np.asarray(cv2.KeyPoint.convert(kps), np.float32).reshape(-1, 2)
        return xy, np.ascontiguousarray(desc)

    def _fill_weak_cells(self, gray: np.ndarray, kps: Any) -> list[Any]:
        """``kps`` where its cells hold their share of ``n``; elsewhere the corners of the
        detection at the lower FAST threshold."""
        gx, gy = self.grid
        quota = max(1, self.n // (gx * gy))
        h, w = gray.shape[:2]
        cell = _cells(kps, w, h, self.grid)
        weak = np.bincount(cell, minlength=gx * gy) < quota
        if not weak.any():
            return list(kps)
        # the second detection only where it is wanted: the weak cells (and a margin, so a
        # corner on a cell border sees its neighbourhood)
        mask = cv2.resize(weak.reshape(gy, gx).astype(np.uint8) * 255, (w, h),
                          interpolation=cv2.INTER_NEAREST)
        mask = cv2.dilate(mask, np.ones((7, 7), np.uint8))
        low = self._low.detect(gray, mask)
        low_cell = _cells(low, w, h, self.grid)
        keep = [k for k, c in zip(kps, cell) if not weak[c]]
        return keep + [k for k, c in zip(low, low_cell) if weak[c]]

    def empty_descriptors(self) -> np.ndarray:
        if self.norm == cv2.NORM_L2:
            return np.zeros((0, 128), np.float32)
        return np.zeros((0, 32 if self.kind == "orb" else 61), np.uint8)


#: the mean grey level :func:`mean_gain` brings an image to
MEAN_TARGET = 128.0


def mean_gain(gray: np.ndarray) -> np.ndarray:
    """``gray`` scaled (saturating) so that its mean grey level is :data:`MEAN_TARGET`: an
    exposure change is mostly a gain, which this undoes; a black image stays as it is."""
    m = float(cv2.mean(gray)[0])
    if m < 1.0:
        return gray
    return cv2.convertScaleAbs(gray, alpha=MEAN_TARGET / m)


def stretch(gray: np.ndarray, lo_q: float = 0.01, hi_q: float = 0.99) -> np.ndarray:
    """``gray`` with its ``lo_q`` .. ``hi_q`` grey-level quantiles mapped onto 0 .. 255
    (saturating); an image of (nearly) one grey level is returned as it is."""
    hist = np.bincount(gray[::2, ::2].reshape(-1), minlength=256).astype(np.float64)
    cdf = np.cumsum(hist) / max(hist.sum(), 1.0)
    lo = int(np.searchsorted(cdf, lo_q))
    hi = int(np.searchsorted(cdf, hi_q))
    if hi - lo < 8:
        return gray
    alpha = 255.0 / (hi - lo)
    return cv2.convertScaleAbs(gray, alpha=alpha, beta=-lo * alpha)


def _cells(kps: Any, width: int, height: int, grid: tuple[int, int]) -> np.ndarray:
    """The grid cell index (row-major) of each keypoint."""
    if not len(kps):
        return np.zeros(0, np.int64)
    pts = np.asarray(cv2.KeyPoint.convert(kps), np.float32).reshape(-1, 2)
    cx = np.clip((pts[:, 0] * grid[0] / width).astype(np.int64), 0, grid[0] - 1)
    cy = np.clip((pts[:, 1] * grid[1] / height).astype(np.int64), 0, grid[1] - 1)
    return cy * grid[0] + cx


def bucket(kps: Any, width: int, height: int, n: int, grid: tuple[int, int]) -> list[Any]:
    """At most ``n`` keypoints: the strongest ``n / cells`` of each grid cell first, then the
    strongest of the rest."""
    if len(kps) <= n:
        return list(kps)
    gx, gy = grid
    resp = np.array([k.response for k in kps], np.float32)
    cell = _cells(kps, width, height, grid)
    order = np.lexsort((-resp, cell))  # by cell, strongest first within a cell
    sorted_cell = cell[order]
    first = np.searchsorted(sorted_cell, sorted_cell, side="left")
    rank = np.arange(order.size) - first
    quota = max(1, n // (gx * gy))
    take = order[rank < quota]
    if take.size < n:
        rest = np.setdiff1d(order, take, assume_unique=True)
        rest = rest[np.argsort(-resp[rest], kind="stable")][: n - take.size]
        take = np.concatenate([take, rest])
    return [kps[i] for i in take[:n]]


def ratio_matches(matcher: Any, q_desc: np.ndarray, db_desc: np.ndarray, ratio: float,
                  mutual: bool = False) -> np.ndarray:
    """``(M, 2)`` index pairs (query, database) passing Lowe's ratio test (and, with
    ``mutual``, whose database feature's best query match is the same feature)."""
    if len(q_desc) < 2 or len(db_desc) < 2:
        return np.zeros((0, 2), np.int64)
    knn = matcher.knnMatch(q_desc, db_desc, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn
             if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not pairs:
        return np.zeros((0, 2), np.int64)
    out = np.array(pairs, np.int64)
    # one database feature may be claimed by several query features: keep none of those
    _, inv, counts = np.unique(out[:, 1], return_inverse=True, return_counts=True)
    out = out[counts[inv] == 1]
    if mutual and len(out):
        back = np.full(len(out), -1, np.int64)
        for m in matcher.match(db_desc[out[:, 1]], q_desc):
            back[m.queryIdx] = m.trainIdx
        out = out[back == out[:, 0]]
    return out


def global_descriptor(gray: np.ndarray) -> np.ndarray:
    """The retrieval map of one grey image (float32, flat): a 40 x 24 thumbnail of the image
    and one of its gradient magnitude, each divided by its mean (exposure drops out).

    Retrieval (:class:`Retrieval`) compares the query's central 32 columns with every
    horizontal position of a keyframe's 40, so a heading that differs by up to about 11
    degrees still lines up; the gradient half keeps where the edges are.
    """
    g = gray.astype(np.float32)
    th = cv2.resize(g, THUMB, interpolation=cv2.INTER_AREA)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.resize(cv2.magnitude(gx, gy), THUMB, interpolation=cv2.INTER_AREA)
    out = [m / max(float(m.mean()), 1e-3) for m in (th, mag)]
    return np.concatenate([m.reshape(-1) for m in out]).astype(np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    v = v - v.mean(axis=-1, keepdims=True)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-6)


class Retrieval:
    """Shift-tolerant normalised cross-correlation of :func:`global_descriptor` maps."""

    def __init__(self, maps: np.ndarray) -> None:
        w, h = THUMB
        k = len(maps)
        m = np.asarray(maps, np.float32).reshape(k, 2, h, w)
        shifts = w - WINDOW + 1
        win = np.stack([m[..., s:s + WINDOW] for s in range(shifts)], axis=1)  # k,S,2,h,WIN
        win = _unit(win.reshape(k, shifts, 2, h * WINDOW))
        self._win = np.ascontiguousarray(win.reshape(k * shifts, 2 * h * WINDOW))
        self._k, self._s = k, shifts

    def scores(self, query_map: np.ndarray) -> np.ndarray:
        """Similarity in [-1, 1] of the query to each keyframe (best shift)."""
        w, h = THUMB
        q = np.asarray(query_map, np.float32).reshape(2, h, w)
        off = (w - WINDOW) // 2
        qv = _unit(q[..., off:off + WINDOW].reshape(2, h * WINDOW)).reshape(-1)
        sc = (self._win @ qv) / 2.0
        return np.asarray(sc.reshape(self._k, self._s).max(axis=1))


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 grey image from BGR (or grey) input."""
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
