"""The one table of topics of the Foxglove views: live (WebSocket) and recorded (MCAP) alike.

Every view writes these topics with these schemas, so one layout
(``deploy/foxglove/youbotloc.json``) opens a live run, a recorded run, an evaluation and a map.
Schemas named ``foxglove.*`` are Foxglove's well-known messages, protobuf-encoded by the SDK;
the ``youbotloc.*`` ones are JSON with the JSON schema below.

Frames: ``map`` (the map, and the poses' frame), ``odom`` (wheel odometry), ``base_link``
(the robot) and ``camera`` (the camera's optical frame: x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbotloc.errors import PluginError, UsageError
from youbotloc.extras import install_hint, missing
from youbotloc.files import check_output

#: the line that says how to install the SDK (:mod:`youbotloc.extras`: the ``viewer`` extra)
EXTRA_HINT = install_hint("foxglove")

FRAMES = ("map", "odom", "base_link", "camera")

#: pose paths: the runtime's ``PoseEstimate.source`` (``geometric`` shows as ``fix``), the
#: base's odometry, the truth where it is known, and an evaluation's fallback
PATHS = {"cnn": "cnn", "geometric": "fix", "fused": "fused", "odometry": "odom",
         "truth": "truth", "fallback": "fallback"}

#: the paths only an evaluation writes (``evaluate --map``: the fallback answer of a frame the
#: localizer refused); a run has no such pose
EVALUATION_PATHS = ("fallback",)


@dataclass(frozen=True)
class Topic:
    """One topic of the views.

    Attributes:
        name: the topic.
        schema: the schema name (``foxglove.*``: protobuf; ``youbotloc.*``: JSON).
        frame_id: the frame its poses or image are in (``""``: none).
        what: what it shows.
    """

    name: str
    schema: str
    frame_id: str
    what: str

    @property
    def encoding(self) -> str:
        """The message encoding: ``protobuf`` for Foxglove's schemas, else ``json``."""
        return "protobuf" if self.schema.startswith("foxglove.") else "json"


def _pose_topics() -> tuple[Topic, ...]:
    out: list[Topic] = []
    for path in PATHS.values():
        frame = "odom" if path == "odom" else "map"
        out.append(Topic(f"/pose/{path}", "foxglove.PoseInFrame", frame,
                         f"the newest {path} pose of base_link"))
        out.append(Topic(f"/trail/{path}", "foxglove.PosesInFrame", frame,
                         f"the last runtime.viewer.trail_length {path} poses"))
    return tuple(out)


TOPICS: tuple[Topic, ...] = (
    Topic("/camera/image", "foxglove.CompressedImage", "camera",
          "the camera frame, JPEG, at most runtime.viewer.jpeg_rate_hz (the localized frames "
          "when the map localizer runs)"),
    Topic("/localize/matches", "foxglove.ImageAnnotations", "camera",
          "the PnP inliers of a localized frame, points on its image (same timestamp)"),
    Topic("/localize/candidates", "foxglove.PosesInFrame", "map",
          "the camera poses of the places verified for a localized frame (retrieval "
          "candidates)"),
    Topic("/localize/status", "youbotloc.LocalizeStatus", "",
          "each localization: verdict (fused, accepted or the reason it gave no pose), "
          "inliers, matches, reprojection error, candidates, compute time"),
    *_pose_topics(),
    Topic("/map/scene", "foxglove.SceneUpdate", "map",
          "the map's keyframes as arrows (camera heading at its height); once, and again to "
          "every client that subscribes later"),
    Topic("/map/points", "foxglove.PointCloud", "map",
          "the map's 3D points (at most runtime.viewer.scene_max_points)"),
    Topic("/tf", "foxglove.FrameTransforms", "",
          "map -> odom (the filter), odom -> base_link (odometry; map -> base_link without "
          "odometry), base_link -> camera"),
    Topic("/status", "foxglove.Log", "", "the STATUS line"),
    Topic("/eval/error", "youbotloc.PoseError", "",
          "each pose against the truth where it is known: dx, dy, dyaw, distance"),
)

#: name -> topic
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}

#: the JSON schemas of the ``youbotloc.*`` topics
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "youbotloc.LocalizeStatus": {
        "type": "object",
        "properties": {
            "frame_seq": {"type": "integer"},
            "accepted": {"type": "boolean", "description": "the localizer accepted the pose"},
            "verdict": {"type": "string",
                        "description": "fused, accepted, or why the frame gave no pose"},
            "reason": {"type": ["string", "null"], "description": "the localizer's reason"},
            "inliers": {"type": "integer"},
            "matches": {"type": "integer"},
            "reproj_px": {"type": ["number", "null"]},
            "candidates": {"type": "integer"},
            "keyframe": {"type": "integer"},
            "compute_ms": {"type": "number"},
        },
    },
    "youbotloc.PoseError": {
        "type": "object",
        "properties": {
            "source": {"type": "string", "description": "cnn, fix, fused or fallback"},
            "dx_m": {"type": "number"},
            "dy_m": {"type": "number"},
            "dyaw_rad": {"type": "number"},
            "error_m": {"type": "number", "description": "the distance to the truth"},
            "error_deg": {"type": "number", "description": "|dyaw| in degrees"},
        },
    },
}


def check_new_recording(path: Path, what: str) -> None:
    """Before any work: the SDK is installed, ``path`` is new and can be written.

    Raises:
        PluginError: foxglove-sdk is missing (the line names the extra).
        UsageError: ``path`` exists or cannot be written.
    """
    require_sdk()
    if path.exists():
        raise UsageError(f"{path}: exists: {what} is refused (remove it first)")
    check_output(path, what=what)


def require_sdk() -> None:
    """Before any work: :class:`PluginError` (the line of :func:`sdk_problem`) without the SDK."""
    problem = sdk_problem()
    if problem:
        raise PluginError(problem)


def sdk_problem() -> str | None:
    """``None`` when foxglove-sdk is importable, else the one line that says what to install
    (the one extras check, :func:`youbotloc.extras.missing`)."""
    if missing(["foxglove"]) is None:
        return None
    return f"the Foxglove views need foxglove-sdk, which is not installed: {EXTRA_HINT}"
