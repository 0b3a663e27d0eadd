"""Settings of the map builder and the localizer (frozen, validated on construction)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from youbotloc.localize.errors import MapError

#: local feature kinds (AKAZE only where the OpenCV build has it)
FEATURES = ("orb", "sift", "akaze")
#: RANSAC flavours of :func:`youbotloc.localize.pnp.solve`
RANSAC_METHODS = ("ap3p", "sqpnp", "epnp", "magsac")
#: where the 3D point of a map feature comes from (``auto``: depth, else stereo, else mono)
DEPTH_SOURCES = ("auto", "depth", "stereo", "mono")


def _check(obj: Any) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise MapError(f"{type(obj).__name__}.{f.name}: must be finite, got {v}")
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0:
            raise MapError(f"{type(obj).__name__}.{f.name}: must be >= 0, got {v}")


@dataclass(frozen=True)
class MapConfig:
    """How a map is built.

    Attributes:
        features: local feature kind (:data:`FEATURES`).
        n_features: features kept per keyframe (before dropping those without 3D).
        grid: (columns, rows) of the bucketing grid that spreads the features over the image.
        depth_source: :data:`DEPTH_SOURCES`.
        keyframe_dist_m, keyframe_angle_deg: a fit frame becomes a keyframe unless a keyframe
            already lies within both this distance and this heading of its camera.
        max_keyframes: upper bound; beyond it keyframes are thinned evenly.
        min_depth_m, max_depth_m: 3D points outside this range are dropped.
        min_points: a keyframe with fewer 3D points is skipped.
        sgbm_disparities: SGBM disparity range (a multiple of 16).
        lr_check_px: left-right consistency tolerance of the stereo disparity.
        fast_threshold, min_fast_threshold: ORB's FAST threshold, and the lower one used in
            grid cells where the first finds too few corners (ORB-SLAM2's iniThFAST 20 and
            minThFAST 7). A map written before these keys existed was built with 10 / 10.
    """

    features: str = "orb"
    n_features: int = 1000
    grid: tuple[int, int] = (8, 5)
    depth_source: str = "auto"
    keyframe_dist_m: float = 0.10
    keyframe_angle_deg: float = 8.0
    max_keyframes: int = 3000
    min_depth_m: float = 0.2
    max_depth_m: float = 12.0
    min_points: int = 50
    sgbm_disparities: int = 144
    lr_check_px: float = 1.0
    fast_threshold: int = 20
    min_fast_threshold: int = 7

    def __post_init__(self) -> None:
        _check(self)
        if self.features not in FEATURES:
            raise MapError(f"map features {self.features!r}: choose one of {', '.join(FEATURES)}")
        if self.depth_source not in DEPTH_SOURCES:
            raise MapError(f"map depth source {self.depth_source!r}: choose one of "
                           f"{', '.join(DEPTH_SOURCES)}")
        if self.n_features < 50 or self.max_keyframes < 1:
            raise MapError("map: n_features must be >= 50 and max_keyframes >= 1")
        if len(self.grid) != 2 or min(self.grid) < 1:
            raise MapError(f"map grid {self.grid}: two positive integers")
        if self.sgbm_disparities < 16 or self.sgbm_disparities % 16:
            raise MapError("map sgbm_disparities: a positive multiple of 16")
        if not self.max_depth_m > self.min_depth_m:
            raise MapError("map: max_depth_m must be above min_depth_m")
        if not 1 <= self.min_fast_threshold <= self.fast_threshold <= 255:
            raise MapError("map: 1 <= min_fast_threshold <= fast_threshold <= 255")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["grid"] = list(self.grid)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise MapError(f"map config: unknown keys {sorted(unknown)}")
        kw = dict(d)
        # maps written before the adaptive FAST threshold used one threshold of 10
        kw.setdefault("fast_threshold", 10)
        kw.setdefault("min_fast_threshold", 10)
        if "grid" in kw:
            kw["grid"] = tuple(int(v) for v in kw["grid"])
        try:
            return cls(**kw)
        except TypeError as err:
            raise MapError(f"map config: {err}") from err


@dataclass(frozen=True)
class LocalizerConfig:
    """How one frame is localized and when the answer is trusted.

    Attributes:
        n_features: features extracted from the query.
        top_k: keyframes ranked by the global descriptor that may become candidates.
        places: at most this many candidates, each at a distinct place (``place_sep_m`` /
            ``place_sep_deg`` apart), are verified geometrically.
        min_places: verify at least this many places (when retrieval offers them) unless the
            first is decisive (``early_exit_inliers``).
        early_exit_inliers: after ``min_places``, stop once the best candidate has this many
            inliers. A place whose ratio-test matches are fewer than ``ambiguity_ratio`` times
            the best inliers can neither win nor be a rival: its PnP is skipped.
        ratio: Lowe's ratio test.
        mutual: also require the keyframe's best match to be the query feature.
        ransac_px: RANSAC / inlier reprojection threshold, pixels.
        ransac_iters: RANSAC iterations.
        ransac_method: the minimal solver inside RANSAC (:data:`RANSAC_METHODS`): ``ap3p``
            (fastest; the refinement makes every method equally exact), ``sqpnp``, ``epnp``,
            or ``magsac`` (cv2.USAC_MAGSAC, about 7x slower here).
        min_matches: fewer ratio-test matches: ``too_few_matches``.
        min_inliers, min_inlier_share: acceptance (calibrated on sim data: docs/localize.md).
        max_reproj_px: RMS reprojection gate of the refined pose.
        min_inlier_cells: share of an 8 x 5 image grid the inliers must reach; fewer is
            ``degenerate`` (matches bunched on one poster or one corner do not fix a pose).
        ambiguity_ratio: a second place whose pose is ``ambiguity_m`` / ``ambiguity_deg`` away
            and has at least this share of the best inliers makes the frame ``ambiguous``.
        prior_gate_m, prior_gate_deg: without ``prior_cov``, keyframes and the fix must lie
            this close to the prior; with it, ``prior_sigmas`` standard deviations (but at least
            ``prior_min_m`` / ``prior_min_deg``) for retrieval and a chi-square gate
            (``prior_chi2``, 3 degrees of freedom) for acceptance.
        local_map_below: when the best place has fewer inliers than this, the query is also
            matched against the local map around its pose (:meth:`MapLocalizer._local_map`):
            up to ``local_map_keyframes`` more keyframes within ``local_map_m`` /
            ``local_map_deg`` of it, solved together (0: never).
        cov_scale: multiplies the inlier covariance (calibrated against actual errors).
        threads: cv2.setNumThreads at open (None: leave OpenCV's setting).
    """

    n_features: int = 1000
    top_k: int = 40
    places: int = 5
    min_places: int = 3
    early_exit_inliers: int = 150
    ratio: float = 0.8
    mutual: bool = False
    ransac_px: float = 2.0
    ransac_iters: int = 300
    ransac_method: str = "ap3p"
    min_matches: int = 40
    min_inliers: int = 60
    min_inlier_share: float = 0.25
    max_reproj_px: float = 1.5
    min_inlier_cells: float = 0.2
    ambiguity_ratio: float = 0.6
    ambiguity_m: float = 0.3
    ambiguity_deg: float = 10.0
    place_sep_m: float = 0.6
    place_sep_deg: float = 45.0
    prior_gate_m: float = 1.0
    prior_gate_deg: float = 30.0
    prior_sigmas: float = 4.0
    prior_min_m: float = 0.3
    prior_min_deg: float = 10.0
    prior_chi2: float = 16.27
    local_map_below: int = 100
    local_map_keyframes: int = 4
    local_map_m: float = 1.0
    local_map_deg: float = 30.0
    cov_scale: float = 6.0
    threads: int | None = None

    def __post_init__(self) -> None:
        _check(self)
        if not 0.0 < self.ratio <= 1.0 or not 0.0 <= self.min_inlier_share <= 1.0:
            raise MapError("localizer: ratio in (0, 1], min_inlier_share in [0, 1]")
        if self.places < 1 or self.top_k < 1 or self.min_inliers < 6 or self.min_matches < 6:
            raise MapError("localizer: places, top_k >= 1; min_inliers, min_matches >= 6")
        if self.ransac_method not in RANSAC_METHODS:
            raise MapError(f"localizer ransac_method {self.ransac_method!r}: choose one of "
                           f"{', '.join(RANSAC_METHODS)}")
        if not self.ransac_px > 0 or not self.max_reproj_px > 0 or not self.cov_scale > 0:
            raise MapError("localizer: ransac_px, max_reproj_px and cov_scale must be > 0")
