"""The ``map:`` and ``localizer:`` sections: how a map is built and calibrated, and how one
frame is localized against it (``youbotloc map build|localize``, ``evaluate --map``, ``run``,
``demo``). Each setting has its default and its check here and nowhere else; the command-line
flags of those commands are derived from these dataclasses (:mod:`youbotloc.config.flags`).

The acceptance gates are learnt per map from the dataset's own held-out ``select`` rows
(:class:`CalibrationConfig`, docs/localize.md). A gate left at ``None`` in ``localizer:`` takes the
map's calibrated value; a map without a calibration uses the conservative :class:`Gates`
defaults. A gate set in YAML or on the command line overrides both.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Literal

from youbotloc.config.parse import check_fields

#: the built-in local feature kinds (AKAZE only where the OpenCV build has it); others come
#: from the registry's ``features`` entry points
FEATURES = ("orb", "sift", "akaze")
#: RANSAC flavours of :func:`youbotloc.localize.pnp.solve`
RANSAC_METHODS = ("ap3p", "sqpnp", "epnp", "magsac")
#: where the 3D point of a map feature comes from (``auto``: depth, else stereo, else mono)
DEPTH_SOURCES = ("auto", "depth", "stereo", "mono")
#: what the fallback of a frame without a fix may be (see docs/localize.md)
FALLBACK_SOURCES = ("auto", "cnn", "retrieval", "prior", "none")


@dataclass(frozen=True)
class Gates:
    """The acceptance gates of a geometric fix, as one map uses them.

    The defaults are the conservative set: what a map without a calibration (too few select
    rows, or no wrong candidate seen) uses. They are strict on purpose: they were set where no
    wrong place came near on simulated frames, and refuse many right places on real ones.

    Attributes:
        ransac_px: RANSAC / inlier reprojection threshold, pixels.
        min_matches: fewer ratio-test matches (or query features): ``too_few_matches``.
        min_inliers: fewer PnP inliers: ``too_few_inliers``.
        min_inlier_share: fewer inliers than this share of the ratio-test matches:
            ``low_inlier_share``.
        max_reproj_px: RMS reprojection error of the refined pose's inliers: ``reprojection``.
        min_inlier_cells: share of an 8 x 5 image grid the inliers must reach: ``degenerate``.
        early_exit_inliers: after ``min_places`` places, stop verifying once the best has
            this many inliers.
        local_map_below: when the best place has fewer inliers, the query is also matched
            against the local map around its pose (0: never).
        cov_scale: multiplies the inlier covariance of a fix (so that its errors are
            consistent with it).
    """

    ransac_px: float = field(default=2.0, metadata={"gt": 0.0, "max": 50.0})
    min_matches: int = field(default=40, metadata={"min": 6, "max": 100_000})
    min_inliers: int = field(default=60, metadata={"min": 6, "max": 100_000})
    min_inlier_share: float = field(default=0.25, metadata={"min": 0.0, "max": 1.0})
    max_reproj_px: float = field(default=1.5, metadata={"gt": 0.0, "max": 50.0})
    min_inlier_cells: float = field(default=0.2, metadata={"min": 0.0, "max": 1.0})
    early_exit_inliers: int = field(default=150, metadata={"min": 6, "max": 100_000})
    local_map_below: int = field(default=100, metadata={"min": 0, "max": 100_000})
    cov_scale: float = field(default=6.0, metadata={"gt": 0.0, "max": 1e6})

    def __post_init__(self) -> None:
        check_fields(self)


#: the names of the calibrated gates (the fields of :class:`Gates`)
GATE_NAMES = tuple(f.name for f in fields(Gates))


@dataclass(frozen=True)
class CalibrationConfig:
    """How ``map build`` learns the gates from the split's select rows (``map.calibration``).

    A first map is built from the train rows; every select row is localized against it with
    no prior and the gates open, each candidate place recording its inliers, inlier share,
    reprojection error, grid coverage and whether it is right. The inlier, share and coverage
    gates are then set ``margin`` above every wrong candidate seen (``1 + margin`` times its
    value), the reprojection gate ``margin`` outside the places they accept.

    Attributes:
        enabled: calibrate (false: the map stores no calibration; the conservative gates).
        min_select_rows: fewer select rows: no calibration, the conservative gates.
        min_wrong: fewer wrong candidates seen: the conservative gates (nothing to set a
            margin over).
        margin: the relative safety margin of every gate over the wrong candidates.
        min_inliers_floor: the inlier gate never goes below this (PnP on a handful of points
            is not a fix, whatever the data say).
        right_m, right_deg: a candidate within both of its row's truth is right.
        wrong_m, wrong_deg: a candidate beyond either is wrong: the gates are set a margin
            above the wrong ones. Between the two it is poor: the right place solved too far
            off, which nothing the gates see tells from a right one; it is counted, not
            margined (accepting it is no worse than a fallback).
        ransac_px: the RANSAC thresholds tried (one pass over the select rows each); the one
            whose gates accept the most select rows wins.
    """

    enabled: bool = True
    min_select_rows: int = field(default=20, metadata={"min": 1, "max": 1_000_000})
    min_wrong: int = field(default=3, metadata={"min": 1, "max": 1_000_000})
    margin: float = field(default=0.5, metadata={"min": 0.0, "max": 10.0})
    min_inliers_floor: int = field(default=15, metadata={"min": 6, "max": 100_000})
    right_m: float = field(default=0.10, metadata={"gt": 0.0, "max": 100.0})
    right_deg: float = field(default=5.0, metadata={"gt": 0.0, "max": 180.0})
    wrong_m: float = field(default=0.30, metadata={"gt": 0.0, "max": 100.0})
    wrong_deg: float = field(default=10.0, metadata={"gt": 0.0, "max": 180.0})
    ransac_px: tuple[float, ...] = field(default=(2.0, 4.0),
                                         metadata={"gt": 0.0, "max": 50.0, "min_len": 1,
                                                   "max_len": 6})

    def __post_init__(self) -> None:
        check_fields(self)
        if self.right_m > self.wrong_m or self.right_deg > self.wrong_deg:
            raise ValueError("right_m/right_deg must not exceed wrong_m/wrong_deg")


@dataclass(frozen=True)
class MapConfig:
    """How a map is built (``map:``).

    Attributes:
        features: the local feature kind, a ``features`` plugin: ``orb``, ``sift``, ``akaze``
            (where OpenCV has it) or one another package adds (``youbotloc plugins``).
        feature_params: the feature kind's own params, checked against its ``Config`` (the
            built-ins have none; a plugin's are listed by ``youbotloc plugins``). Stored in the
            map, so queries are described as the map was.
        n_features: features kept per keyframe (before dropping those without 3D).
        grid: (columns, rows) of the bucketing grid that spreads the features over the image.
        depth_source: :data:`DEPTH_SOURCES`.
        keyframe_dist_m, keyframe_angle_deg: a fit frame becomes a keyframe unless a keyframe
            already lies within this distance of its camera centre and this angle of its
            viewing direction (the optical axes' angle: 6-DoF, so a tilting or rolling camera
            gets keyframes where a planar heading would see none).
        max_keyframes: upper bound; beyond it keyframes are thinned evenly.
        min_depth_m, max_depth_m: 3D points outside this range are dropped.
        depth_edge_rel, depth_edge_px: a depth pixel whose neighbourhood (``2 depth_edge_px
            + 1`` pixels square) spreads over more than ``depth_edge_rel`` of its depth, or
            holds a hole, is on a depth edge: no 3D point there (Kinect-type depth is least
            reliable there, and a few pixels of misregistration put the point on the wrong
            side).
        min_points: a keyframe with fewer 3D points is skipped.
        sgbm_disparities: SGBM disparity range (a multiple of 16).
        lr_check_px: left-right consistency tolerance of the stereo disparity.
        fast_threshold, min_fast_threshold: ORB's FAST threshold, and the lower one used in
            grid cells where the first finds too few corners (ORB-SLAM2's iniThFAST 20 and
            minThFAST 7). A map written before these keys existed was built with 10 / 10.
        normalize: grey-level normalisation before feature extraction, the same for the map
            and the queries, so that exposure changes between mapping and query move no FAST
            threshold: ``mean`` scales each image to a mean grey level of 128 (undoes a
            gain), ``stretch`` maps its 1st..99th percentile onto 0..255, ``none``.
        calibration: :class:`CalibrationConfig`.
    """

    features: str = field(default="orb", metadata={"min_len": 1})
    feature_params: dict[str, Any] = field(default_factory=dict)
    n_features: int = field(default=1000, metadata={"min": 50, "max": 100_000})
    grid: tuple[int, int] = field(default=(8, 5), metadata={"min": 1, "max": 1000})
    depth_source: Literal["auto", "depth", "stereo", "mono"] = "auto"
    keyframe_dist_m: float = field(default=0.10, metadata={"min": 0.0, "max": 1000.0})
    keyframe_angle_deg: float = field(default=8.0, metadata={"min": 0.0, "max": 180.0})
    max_keyframes: int = field(default=3000, metadata={"min": 1, "max": 10_000_000})
    min_depth_m: float = field(default=0.2, metadata={"min": 0.0, "max": 1000.0})
    max_depth_m: float = field(default=12.0, metadata={"gt": 0.0, "max": 1000.0})
    depth_edge_rel: float = field(default=0.05, metadata={"gt": 0.0, "max": 10.0})
    depth_edge_px: int = field(default=2, metadata={"min": 1, "max": 20})
    min_points: int = field(default=50, metadata={"min": 0, "max": 1_000_000})
    sgbm_disparities: int = field(default=144, metadata={"min": 16, "max": 1024})
    lr_check_px: float = field(default=1.0, metadata={"min": 0.0, "max": 100.0})
    fast_threshold: int = field(default=20, metadata={"min": 1, "max": 255})
    min_fast_threshold: int = field(default=7, metadata={"min": 1, "max": 255})
    normalize: Literal["mean", "stretch", "none"] = "mean"
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.depth_source not in DEPTH_SOURCES:
            raise ValueError(f"depth_source {self.depth_source!r}: choose one of "
                             f"{', '.join(DEPTH_SOURCES)}")
        if len(self.grid) != 2 or min(self.grid) < 1:
            raise ValueError(f"grid {self.grid}: two positive integers")
        if self.sgbm_disparities % 16:
            raise ValueError("sgbm_disparities: a positive multiple of 16")
        if not self.max_depth_m > self.min_depth_m:
            raise ValueError("max_depth_m must be above min_depth_m")
        if not self.min_fast_threshold <= self.fast_threshold:
            raise ValueError("min_fast_threshold must not exceed fast_threshold")


@dataclass(frozen=True)
class LocalizerConfig:
    """How one frame is localized and when the answer is trusted (``localizer:``).

    The gates (the fields of :class:`Gates`) default to ``None``: the map's calibrated value,
    else the conservative one. Set one to override the map.

    Attributes:
        n_features: features extracted from the query.
        top_k: keyframes ranked by the global descriptor that may become candidates.
        places: at most this many candidates, each at a distinct place (``place_sep_m`` /
            ``place_sep_deg`` apart), are verified geometrically.
        min_places: verify at least this many places (when retrieval offers them, so that a
            look-alike place among them is caught); past them, stop as soon as the best has
            ``min_inliers``. A place whose ratio-test matches are fewer than
            ``ambiguity_ratio`` times the best inliers can neither win nor be a rival: its PnP
            is skipped, and so is its full matching when every ``precheck_stride``-th query
            feature, at twice the rate it matches, would not reach that bound.
        precheck_stride: the stride of that cheap look (0: always match in full).
        ratio: Lowe's ratio test.
        mutual: also require the keyframe's best match to be the query feature.
        ransac_iters: RANSAC iterations.
        ransac_method: the minimal solver inside RANSAC (:data:`RANSAC_METHODS`): ``ap3p``
            (fastest; the refinement makes every method equally exact), ``sqpnp``, ``epnp``,
            or ``magsac`` (cv2.USAC_MAGSAC, about 7x slower here).
        ambiguity_ratio, ambiguity_m, ambiguity_deg: a second place whose pose is
            ``ambiguity_m`` / ``ambiguity_deg`` away and has at least ``ambiguity_ratio`` of
            the best inliers makes the frame ``ambiguous``.
        prior_gate_m, prior_gate_deg: without ``prior_cov``, keyframes and the fix must lie
            this close to the prior; with it, ``prior_sigmas`` standard deviations (but at least
            ``prior_min_m`` / ``prior_min_deg``) for retrieval and a chi-square gate
            (``prior_chi2``, 3 degrees of freedom) for acceptance.
        local_map_keyframes, local_map_m, local_map_deg: the local map: up to this many more
            keyframes within this distance and heading of the best place's pose.
        fallback: the pose of a frame without a fix: ``auto`` (the source that did best on
            the select rows, among those at hand), ``cnn``, ``retrieval`` (the best-verified
            keyframe's pose), ``prior``, or ``none``.
        threads: cv2.setNumThreads at open (None: leave OpenCV's setting).
        ransac_px, min_matches, min_inliers, min_inlier_share, max_reproj_px, min_inlier_cells,
            early_exit_inliers, local_map_below, cov_scale: the gates (:class:`Gates`);
            ``None``: the map's.
    """

    n_features: int = field(default=1000, metadata={"min": 50, "max": 100_000})
    top_k: int = field(default=40, metadata={"min": 1, "max": 100_000})
    places: int = field(default=5, metadata={"min": 1, "max": 1000})
    min_places: int = field(default=3, metadata={"min": 1, "max": 1000})
    ratio: float = field(default=0.8, metadata={"gt": 0.0, "max": 1.0})
    mutual: bool = False
    ransac_iters: int = field(default=300, metadata={"min": 1, "max": 1_000_000})
    ransac_method: Literal["ap3p", "sqpnp", "epnp", "magsac"] = "ap3p"
    ambiguity_ratio: float = field(default=0.6, metadata={"min": 0.0, "max": 1.0})
    ambiguity_m: float = field(default=0.3, metadata={"min": 0.0, "max": 1000.0})
    ambiguity_deg: float = field(default=10.0, metadata={"min": 0.0, "max": 180.0})
    place_sep_m: float = field(default=0.6, metadata={"min": 0.0, "max": 1000.0})
    place_sep_deg: float = field(default=45.0, metadata={"min": 0.0, "max": 180.0})
    prior_gate_m: float = field(default=1.0, metadata={"min": 0.0, "max": 1e6})
    prior_gate_deg: float = field(default=30.0, metadata={"min": 0.0, "max": 180.0})
    prior_sigmas: float = field(default=4.0, metadata={"gt": 0.0, "max": 1000.0})
    prior_min_m: float = field(default=0.3, metadata={"min": 0.0, "max": 1e6})
    prior_min_deg: float = field(default=10.0, metadata={"min": 0.0, "max": 180.0})
    prior_chi2: float = field(default=16.27, metadata={"gt": 0.0, "max": 1e6})
    precheck_stride: int = field(default=5, metadata={"min": 0, "max": 1000})
    local_map_keyframes: int = field(default=4, metadata={"min": 0, "max": 1000})
    local_map_m: float = field(default=1.0, metadata={"min": 0.0, "max": 1e6})
    local_map_deg: float = field(default=30.0, metadata={"min": 0.0, "max": 180.0})
    fallback: Literal["auto", "cnn", "retrieval", "prior", "none"] = "auto"
    threads: int | None = field(default=None, metadata={"min": 0, "max": 256})
    ransac_px: float | None = field(default=None, metadata={"gt": 0.0, "max": 50.0})
    min_matches: int | None = field(default=None, metadata={"min": 6, "max": 100_000})
    min_inliers: int | None = field(default=None, metadata={"min": 6, "max": 100_000})
    min_inlier_share: float | None = field(default=None, metadata={"min": 0.0, "max": 1.0})
    max_reproj_px: float | None = field(default=None, metadata={"gt": 0.0, "max": 50.0})
    min_inlier_cells: float | None = field(default=None, metadata={"min": 0.0, "max": 1.0})
    early_exit_inliers: int | None = field(default=None, metadata={"min": 6, "max": 100_000})
    local_map_below: int | None = field(default=None, metadata={"min": 0, "max": 100_000})
    cov_scale: float | None = field(default=None, metadata={"gt": 0.0, "max": 1e6})

    def __post_init__(self) -> None:
        check_fields(self)
        if self.ransac_method not in RANSAC_METHODS:
            raise ValueError(f"ransac_method {self.ransac_method!r}: choose one of "
                             f"{', '.join(RANSAC_METHODS)}")
        if self.fallback not in FALLBACK_SOURCES:
            raise ValueError(f"fallback {self.fallback!r}: choose one of "
                             f"{', '.join(FALLBACK_SOURCES)}")

    def overrides(self) -> dict[str, Any]:
        """The gates this config sets (the rest come from the map)."""
        return {n: getattr(self, n) for n in GATE_NAMES if getattr(self, n) is not None}

    def gates(self, calibrated: Gates | None) -> Gates:
        """The gates in force: these overrides on top of the map's calibrated gates (or the
        conservative :class:`Gates` when the map has none)."""
        from dataclasses import replace
        return replace(calibrated or Gates(), **self.overrides())


