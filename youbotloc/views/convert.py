"""The project's types as Foxglove schema messages: pure functions, no I/O.

Poses are planar (``Pose2D``: x, y in metres, yaw in radians about +z) and become 3D poses at
height 0 (or the camera's height for keyframes); 4x4 matrices keep their full rotation. Times
are int nanoseconds on the run's clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point2,
    PointCloud,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from youbotloc.geometry import camera_planar, wrap_angle
from youbotloc.images import encode_image, scale_image
from youbotloc.localize.api import GeometricFix, MapGeometry
from youbotloc.types import Pose2D
from youbotloc.youbot.kinematics import matrix_to_rpy

GREEN = Color(r=0.1, g=0.85, b=0.2, a=1.0)
RED = Color(r=0.95, g=0.2, b=0.15, a=1.0)
BLUE = Color(r=0.2, g=0.5, b=1.0, a=0.8)
WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
SHADE = Color(r=0.0, g=0.0, b=0.0, a=0.6)


def timestamp(t_ns: int) -> Timestamp:
    """A Foxglove timestamp of ``t_ns`` (negative times clamp to 0)."""
    t = max(0, int(t_ns))
    return Timestamp(t // 1_000_000_000, t % 1_000_000_000)


def quaternion(roll: float, pitch: float, yaw: float) -> Quaternion:
    """The rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` as a unit quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(x=sr * cp * cy - cr * sp * sy, y=cr * sp * cy + sr * cp * sy,
                      z=cr * cp * sy - sr * sp * cy, w=cr * cp * cy + sr * sp * sy)


def _planar(p: Pose2D, z: float = 0.0) -> tuple[Vector3, Quaternion]:
    return (Vector3(x=float(p.x), y=float(p.y), z=float(z)),
            quaternion(0.0, 0.0, float(p.yaw)))


def _matrix(t: np.ndarray) -> tuple[Vector3, Quaternion]:
    t = np.asarray(t, dtype=float).reshape(4, 4)
    roll, pitch, yaw = matrix_to_rpy(t)
    return (Vector3(x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
            quaternion(roll, pitch, yaw))


def planar_pose(p: Pose2D, z: float = 0.0) -> Pose:
    """A planar pose at height ``z``, yaw about +z."""
    position, orientation = _planar(p, z)
    return Pose(position=position, orientation=orientation)


def matrix_pose(t: np.ndarray) -> Pose:
    """A 4x4 rigid transform as a pose (translation and full rotation)."""
    position, orientation = _matrix(t)
    return Pose(position=position, orientation=orientation)


def pose_in_frame(t_ns: int, p: Pose2D, frame_id: str) -> PoseInFrame:
    return PoseInFrame(timestamp=timestamp(t_ns), frame_id=frame_id, pose=planar_pose(p))


def poses_in_frame(t_ns: int, poses: Iterable[Pose2D], frame_id: str) -> PosesInFrame:
    return PosesInFrame(timestamp=timestamp(t_ns), frame_id=frame_id,
                        poses=[planar_pose(p) for p in poses])


def transform(t_ns: int, parent: str, child: str, pose: Pose2D | np.ndarray) -> FrameTransform:
    """``child`` in ``parent``: a planar pose or a 4x4 matrix."""
    translation, rotation = _matrix(pose) if isinstance(pose, np.ndarray) else _planar(pose)
    return FrameTransform(timestamp=timestamp(t_ns), parent_frame_id=parent,
                          child_frame_id=child, translation=translation, rotation=rotation)


def transforms(items: Iterable[FrameTransform]) -> FrameTransforms:
    return FrameTransforms(transforms=list(items))


def jpeg_image(t_ns: int, image_bgr: np.ndarray, *, quality: int, max_width: int = 0,
               frame_id: str = "camera") -> tuple[CompressedImage, float]:
    """The frame as JPEG, scaled down to ``max_width`` (0: as it is); returns the message and
    the scale applied (to draw pixel coordinates on it)."""
    img, scale = scale_image(image_bgr, max_width=max_width)
    data = encode_image(img, "jpeg", quality)
    return (CompressedImage(timestamp=timestamp(t_ns), frame_id=frame_id, data=data,
                            format="jpeg"), scale)


def match_annotations(t_ns: int, fix: GeometricFix, verdict: str, *, scale: float = 1.0,
                      max_matches: int = 500) -> ImageAnnotations:
    """The fix's PnP inliers as points on its image (green when it gave a pose, red when
    not), and a line of text: the verdict, inliers of matches."""
    pts: list[Point2] = []
    uv = fix.inlier_uv
    if uv is not None and len(uv) and max_matches > 0:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if len(uv) > max_matches:
            uv = uv[np.linspace(0, len(uv) - 1, max_matches).astype(int)]
        pts = [Point2(x=float(u * scale), y=float(v * scale)) for u, v in uv]
    good = verdict in ("fused", "accepted")
    colour = GREEN if good else RED
    points = [PointsAnnotation(timestamp=timestamp(t_ns), type=PointsAnnotationType.Points,
                               points=pts, outline_color=colour, thickness=4.0)] if pts else []
    text = f"{verdict}: {fix.inliers} inliers of {fix.matches} matches"
    label = TextAnnotation(timestamp=timestamp(t_ns), position=Point2(x=4.0, y=4.0), text=text,
                           font_size=14.0, text_color=colour if good else WHITE,
                           background_color=SHADE)
    return ImageAnnotations(timestamp=timestamp(t_ns), points=points, texts=[label])


def candidate_poses(t_ns: int, fix: GeometricFix, keyframes: np.ndarray | None
                    ) -> PosesInFrame:
    """The camera poses of the places verified for a frame: each place's own solution where
    it has one, else its keyframe's pose (when the map's keyframes are known)."""
    poses: list[Pose] = []
    for place in fix.places:
        t_cam = place.t_map_cam
        if t_cam is None and keyframes is not None and 0 <= place.keyframe < len(keyframes):
            t_cam = keyframes[place.keyframe]
        if t_cam is not None:
            t_cam = np.asarray(t_cam, dtype=float)
            poses.append(planar_pose(camera_planar(t_cam), float(t_cam[2, 3])))
    return PosesInFrame(timestamp=timestamp(t_ns), frame_id="map", poses=poses)


def localize_status(frame_seq: int, fix: GeometricFix, verdict: str) -> dict[str, Any]:
    """One localization as the ``youbotloc.LocalizeStatus`` JSON object."""
    return {"frame_seq": int(frame_seq), "accepted": bool(fix.accepted), "verdict": verdict,
            "reason": fix.reason, "inliers": int(fix.inliers), "matches": int(fix.matches),
            "reproj_px": float(fix.reproj_px) if math.isfinite(fix.reproj_px) else None,
            "candidates": int(fix.candidates), "keyframe": int(fix.keyframe),
            "compute_ms": float(fix.compute_ms)}


def pose_error(source: str, pose: Pose2D, truth: Pose2D) -> dict[str, Any]:
    """``pose`` against ``truth`` as the ``youbotloc.PoseError`` JSON object."""
    dx, dy = pose.x - truth.x, pose.y - truth.y
    dyaw = wrap_angle(pose.yaw - truth.yaw)
    return {"source": source, "dx_m": dx, "dy_m": dy, "dyaw_rad": dyaw,
            "error_m": math.hypot(dx, dy), "error_deg": abs(math.degrees(dyaw))}


def log_message(t_ns: int, text: str, *, level: LogLevel = LogLevel.Info,
                name: str = "youbotloc") -> Log:
    return Log(timestamp=timestamp(t_ns), level=level, message=text, name=name)


def even_subset(n: int, at_most: int) -> np.ndarray:
    """Indices of at most ``at_most`` of ``n`` items, spread evenly."""
    if n <= at_most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max(at_most, 0)).astype(int))


def map_scene(geometry: MapGeometry, *, t_ns: int = 0) -> SceneUpdate:
    """The map's keyframes as arrows along the camera's heading at its height (one entity)."""
    arrows = []
    for t_cam in np.asarray(geometry.keyframes, dtype=float).reshape(-1, 4, 4):
        arrows.append(ArrowPrimitive(pose=planar_pose(camera_planar(t_cam), float(t_cam[2, 3])),
                                     shaft_length=0.12, shaft_diameter=0.015,
                                     head_length=0.05, head_diameter=0.04, color=BLUE))
    entity = SceneEntity(timestamp=timestamp(t_ns), frame_id="map", id="keyframes",
                         arrows=arrows)
    return SceneUpdate(entities=[entity])


def map_points(geometry: MapGeometry, *, t_ns: int = 0, max_points: int = 50_000) -> PointCloud:
    """The map's points (an even subset of at most ``max_points``) as x, y, z float32."""
    xyz = np.asarray(geometry.points, dtype=np.float32).reshape(-1, 3)
    xyz = xyz[even_subset(len(xyz), max_points)]
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    f32 = PackedElementFieldNumericType.Float32
    fields = [PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")]
    return PointCloud(timestamp=timestamp(t_ns), frame_id="map", pose=planar_pose(Pose2D(0, 0, 0)),
                      point_stride=12, fields=fields, data=np.ascontiguousarray(xyz).tobytes())
