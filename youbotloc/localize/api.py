"""What a geometric localizer answers: the contract between the map and its users.

The map localizer (:mod:`youbotloc.localize`) places one camera frame in a prebuilt map by
retrieval, local-feature matching and PnP. Its answer is a :class:`GeometricFix`: either an
accepted pose with a covariance, or a rejection with one reason from :data:`REJECT_REASONS`.
A rejected frame gives no pose at all: the caller never publishes a retrieved keyframe's pose
as if it were a fix.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from youbotloc.types import Pose2D

#: why a frame got no geometric fix (counted by reason in evaluate, the runtime and status)
REJECT_REASONS = (
    "no_candidates",      # retrieval (and the prior gate) left no keyframe to try
    "too_few_matches",    # too few ratio-test matches to any candidate
    "too_few_inliers",    # PnP + RANSAC found too few inliers
    "low_inlier_share",   # inliers are too small a share of the matches
    "reprojection",       # the refined pose's reprojection error is over the gate
    "far_from_prior",     # the pose disagrees with the prior (odometry / last fix / CNN)
    "ambiguous",          # two candidates verify at different places with similar support
    "degenerate",         # the points do not constrain the pose (a blank wall, a line)
    "non_finite",         # the solver returned NaN or inf
)


@dataclass(frozen=True)
class PlaceCheck:
    """One candidate place verified for a frame (what the gates looked at).

    Attributes:
        keyframe: the map keyframe.
        matches: ratio-test matches to it; ``inliers``, ``reproj_px``, ``cells`` (share of the
            image grid the inliers cover) of its PnP solution (0 / NaN when unsolved).
        pose: the planar pose of its solution (label frame), None when unsolved.
        t_map_cam: the 6-DoF camera pose of its solution, None when unsolved.
        local: the local-map solution around the best place (several keyframes together).
    """

    keyframe: int
    matches: int
    inliers: int = 0
    reproj_px: float = float("nan")
    cells: float = 0.0
    pose: Pose2D | None = None
    t_map_cam: np.ndarray | None = None
    local: bool = False

    @property
    def share(self) -> float:
        """Inliers as a share of the matches."""
        return self.inliers / self.matches if self.matches else 0.0


@dataclass(frozen=True)
class GeometricFix:
    """One frame's geometric localization.

    Attributes:
        accepted: the pose passed every acceptance test.
        reason: ``None`` when accepted, else one of :data:`REJECT_REASONS`.
        pose: planar pose (metres, radians) in the map's label frame (``label_frame``:
            the camera's planar pose or the base's); ``None`` when rejected.
        cov: 3x3 covariance of (x, y, yaw) in m² and rad², from the inliers; ``None`` when
            rejected.
        t_map_cam: the 6-DoF camera pose (4x4) behind ``pose``; ``None`` when rejected.
        inliers, matches: PnP inliers and ratio-test matches of the chosen candidate.
        reproj_px: RMS reprojection error of the inliers, pixels.
        keyframe: the map keyframe the pose was verified against (-1 if none).
        candidates: how many keyframes were verified geometrically.
        compute_ms: wall-clock compute time of this call, milliseconds.
        places: every place verified (:class:`PlaceCheck`), in the order tried; ``chosen``
            indexes the one the gates were applied to (-1: none).
        raw_cov: the chosen solution's planar covariance before ``cov_scale`` (accepted or
            not; None when unsolved): what calibration compares with the actual errors.
        fallback, fallback_source, fallback_cov: for a rejected frame, the pose to publish
            in its place when a single-frame answer is wanted, where it came from
            (``retrieval``: the best-verified keyframe's pose; ``prior``) and that source's
            covariance as measured on the map's select rows (None when unmeasured). A
            fallback is never a fix: it is not fused and not counted as accepted.
        inlier_uv: the chosen solution's PnP inliers as (N, 2) float32 pixel coordinates of
            the frame as given (before undistortion), for drawing; None when unsolved.
    """

    accepted: bool
    reason: str | None = None
    pose: Pose2D | None = None
    cov: np.ndarray | None = None
    t_map_cam: np.ndarray | None = None
    inliers: int = 0
    matches: int = 0
    reproj_px: float = float("nan")
    keyframe: int = -1
    candidates: int = 0
    compute_ms: float = 0.0
    places: tuple[PlaceCheck, ...] = ()
    chosen: int = -1
    raw_cov: np.ndarray | None = None
    fallback: Pose2D | None = None
    fallback_source: str | None = None
    fallback_cov: np.ndarray | None = None
    inlier_uv: np.ndarray | None = None


@dataclass(frozen=True)
class MapGeometry:
    """What a map looks like in 3D, for views: its keyframes and its points.

    Attributes:
        keyframes: (K, 4, 4) camera poses ``T_map_cam`` of the keyframes (camera: x right, y
            down, z forward).
        points: (N, 3) map points in metres, map frame.
    """

    keyframes: np.ndarray
    points: np.ndarray


class Localizer(Protocol):
    """Anything that localizes single frames against a map."""

    #: what the poses locate: ``camera`` or ``base`` (as the training labels)
    label_frame: str
    #: the map file's SHA-256
    sha256: str
    #: the (width, height) of the frames the map was built from; (0, 0): any
    image_size: tuple[int, int]

    def close(self) -> None:
        """Release the map."""
        ...

    def localize(self, image_bgr: np.ndarray, *, prior: Pose2D | None = None,
                 prior_cov: np.ndarray | None = None) -> GeometricFix:
        """Localize one rectified frame (the map's eye and size). ``prior`` / ``prior_cov``
        (the fused estimate, or odometry since the last fix) gate retrieval and acceptance."""
        ...
