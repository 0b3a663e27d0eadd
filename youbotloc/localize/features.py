"""Local features (spread over the image by grid bucketing), matching, and the global
descriptor used for retrieval.

A feature kind (``map.features``) is a plugin of the registry's ``features`` kind: a
:class:`FeatureKind` subclass with a ``Config`` dataclass of its own params (none for the
built-ins ``orb``, ``sift`` and ``akaze``) and the OpenCV detector it describes with. The
:class:`Extractor` loads it by name, then does what every kind shares: grey-level
normalisation, grid bucketing and the second FAST pass in weak cells (where the kind has one).
Another package adds one with a single entry point, as it adds a driver::

    [project.entry-points."youbotloc.features"]
    brisk = "mypkg.features:BriskFeatures"
"""

from __future__ import annotations

from typing import Any, ClassVar

import cv2
import numpy as np

from youbotloc import registry
from youbotloc.config.parse import Source
from youbotloc.errors import ConfigError, PluginError
from youbotloc.localize.errors import MapError

#: ORB's border and patch (pixels): small enough to keep corners near the image edge
ORB_EDGE = 19


class FeatureKind:
    """A local-feature kind: what :class:`Extractor` needs of a ``features`` plugin.

    Made as ``Kind(config, n, fast)``: ``config`` its ``Config``, ``n`` the features the
    extractor keeps (detect about three times as many), ``fast`` the (high, low) FAST
    thresholds of ``map.fast_threshold`` / ``map.min_fast_threshold`` (for kinds that detect
    with FAST). It sets ``detector`` (an OpenCV ``Feature2D``: ``detect(gray, mask)`` and
    ``compute(gray, keypoints)``) and ``low``, a second detector for the grid cells where
    ``detector`` finds too few corners (``None``: no second pass). ``norm`` is the OpenCV norm
    its descriptors are matched with, ``descriptor`` the (length, dtype) of one. A classmethod
    ``check_available() -> str | None`` says why it cannot run here.
    """

    Config: ClassVar[type] = registry.NoParams
    norm: ClassVar[int] = cv2.NORM_HAMMING
    descriptor: ClassVar[tuple[int, Any]] = (32, np.uint8)

    def __init__(self, config: Any, n: int, fast: tuple[int, int]) -> None:
        self.config = config
        self.detector: Any = None
        self.low: Any = None

    @classmethod
    def check_available(cls) -> str | None:
        return None


class OrbFeatures(FeatureKind):
    """ORB (binary, 32 bytes), with a second detection at the lower FAST threshold."""

    def __init__(self, config: Any, n: int, fast: tuple[int, int]) -> None:
        super().__init__(config, n, fast)
        self.detector = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=3 * n, fastThreshold=fast[0], edgeThreshold=ORB_EDGE, patchSize=ORB_EDGE)
        if fast[1] < fast[0]:
            self.low = cv2.ORB_create(  # type: ignore[attr-defined]
                nfeatures=3 * n, fastThreshold=fast[1], edgeThreshold=ORB_EDGE,
                patchSize=ORB_EDGE)


class SiftFeatures(FeatureKind):
    """SIFT (128 floats); no FAST thresholds."""

    norm = cv2.NORM_L2
    descriptor = (128, np.float32)

    def __init__(self, config: Any, n: int, fast: tuple[int, int]) -> None:
        super().__init__(config, n, fast)
        self.detector = cv2.SIFT_create(nfeatures=3 * n)  # type: ignore[attr-defined]


class AkazeFeatures(FeatureKind):
    """AKAZE (binary, 61 bytes), where the OpenCV build has it; no FAST thresholds."""

    descriptor = (61, np.uint8)

    @classmethod
    def check_available(cls) -> str | None:
        if not hasattr(cv2, "AKAZE_create"):
            return "features akaze: this OpenCV build has no AKAZE (use orb or sift)"
        return None

    def __init__(self, config: Any, n: int, fast: tuple[int, int]) -> None:
        super().__init__(config, n, fast)
        self.detector = cv2.AKAZE_create()  # type: ignore[attr-defined]


def feature_kind(kind: str, n: int, fast: tuple[int, int],
                 params: dict[str, Any] | None = None) -> FeatureKind:
    """The ``features`` plugin ``kind``, its ``params`` checked against its ``Config``.

    Raises:
        MapError: one line: an unknown kind, one that cannot run here, or bad params.
    """
    known = registry.names("features")
    if kind not in known:
        raise MapError(f"unknown feature kind {kind!r} (kinds: {', '.join(known)})")
    try:
        cls, config = registry.configure("features", kind, dict(params or {}),
                                         Source(name=f"features {kind!r}"))
    except (ConfigError, PluginError) as err:
        raise MapError(str(err)) from err
    reason = registry.unavailable(cls)
    if reason:
        raise MapError(reason)
    made = cls(config, n, fast)
    if not isinstance(made, FeatureKind):
        raise MapError(f"features {kind!r}: {type(made).__name__} is not a FeatureKind")
    return made

#: (width, height) of the retrieval thumbnails, and the query window's width in columns
THUMB = (40, 24)
WINDOW = 26


class Extractor:
    """Detects ``n`` keypoints spread over a ``grid`` and describes them, with the feature
    kind ``kind`` (a registered ``features`` plugin, :func:`feature_kind`; ``params`` for its
    ``Config``).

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
                 fast: tuple[int, int] = (20, 7), normalize: str = "none",
                 params: dict[str, Any] | None = None) -> None:
        if normalize not in ("none", "stretch", "mean"):
            raise MapError(f"unknown grey-level normalisation {normalize!r}")
        self.normalize = normalize
        self.kind, self.n, self.grid = kind, int(n), grid
        self.fast = (int(fast[0]), int(fast[1]))
        self.features = feature_kind(kind, self.n, self.fast, params)
        self._det: Any = self.features.detector
        self._low: Any = self.features.low
        self.norm = self.features.norm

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
        size, dtype = self.features.descriptor
        return np.zeros((0, size), dtype)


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
