"""``evaluation.mcap``: an evaluation with a map, frame by frame, on the views' topics.

Each scored row is one instant of the file, at the frame's own time (``labels.csv``
``t_ns``, host_mono), so the frames can be stepped through in Foxglove with the shipped layout
(``deploy/foxglove/youbotloc.json``) as a recorded run is:

* ``/camera/image``: the frame (JPEG at ``runtime.viewer.jpeg_quality``, at most
  ``image_max_width`` wide), with ``/localize/matches`` (its PnP inliers, green accepted or red
  refused, and the verdict), ``/localize/candidates`` and ``/localize/status`` (the verdict:
  ``accepted`` or the refusal reason);
* ``/pose/truth``, ``/pose/cnn``, ``/pose/fix`` (accepted fixes), ``/pose/fused`` (the
  single-frame answer: the fix, else the fallback) and ``/pose/fallback`` (that fallback, on
  refused frames), each with its trail;
* ``/eval/error``: each of those poses against the truth (the errors of ``predictions.csv``);
* ``/status``: one line per frame (row, image, the errors and the verdict);
* ``/map/scene`` and ``/map/points`` once, at the first frame's time.

The poses are of what the labels locate (the dataset's ``label_frame``: the camera's planar
pose, or the base's). Needs foxglove-sdk (the ``viewer`` extra); :func:`plan_views` decides
before any work whether the file is written.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.runtime import ViewerConfig
from youbotloc.dataset.format import Dataset
from youbotloc.errors import PluginError, UsageError
from youbotloc.evaluate.report import Evaluation
from youbotloc.files import check_output
from youbotloc.images import read_image
from youbotloc.localize.api import MapGeometry
from youbotloc.types import Frame, Pose2D, PoseEstimate
from youbotloc.views import topics

log = logging.getLogger(__name__)

#: the file's name in the report folder
MCAP_NAME = "evaluation.mcap"
#: an evaluation images every frame: the views' rate limit set as high as it goes
EVERY_FRAME_HZ = 1000.0


def plan_views(*, enabled: bool, map_path: str | Path | None, out: Path | None,
               mcap: str | Path | None) -> Path | None:
    """Where ``evaluation.mcap`` goes, or None; checked before any work.

    ``--mcap FILE`` asks for it: refused (one line) without ``--map`` or without the SDK. The
    default (``evaluate.views``, with ``--map``, beside the report) is skipped with a warning
    when the SDK is missing, and off with ``--no-views``.

    Raises:
        UsageError: ``--mcap`` without ``--map``, or an unwritable path.
        PluginError: ``--mcap`` without foxglove-sdk.
    """
    if mcap is not None and map_path is None:
        raise UsageError(f"--mcap {mcap}: the evaluation's views need --map")
    if not enabled or map_path is None or (mcap is None and out is None):
        return None
    problem = topics.sdk_problem()
    if problem:
        if mcap is not None:
            raise PluginError(problem)
        log.warning("%s not written: %s (or --no-views)", MCAP_NAME, problem)
        return None
    path = Path(mcap) if mcap is not None else out / MCAP_NAME  # type: ignore[operator]
    check_output(path, what="the evaluation's views (choose another --mcap)")
    return path


def views_config(viewer: ViewerConfig | None) -> ViewerConfig:
    """``runtime.viewer`` as an evaluation uses it: every frame imaged."""
    return dataclasses.replace(viewer or ViewerConfig(), address=None,
                               jpeg_rate_hz=EVERY_FRAME_HZ)


def _pose(row: np.ndarray) -> Pose2D | None:
    """(x_m, y_m, yaw_deg) as a pose, None where not finite."""
    if not np.all(np.isfinite(row)):
        return None
    return Pose2D(float(row[0]), float(row[1]), math.radians(float(row[2])))


def _status_line(row: int, image: str, errors: dict[str, float], verdict: str,
                 fallback: str | None) -> str:
    parts = [f"row {row} {image}: {verdict}"]
    parts += [f"{k} {v:.3f} m" for k, v in errors.items()]
    if fallback and verdict != "accepted":
        parts.append(f"fused from the {fallback} fallback")
    return ", ".join(parts)


def write_views(path: Path, ev: Evaluation, ds: Dataset, geometry: MapGeometry,
                viewer: ViewerConfig | None = None) -> dict[str, int]:
    """Write ``evaluation.mcap`` of an evaluation with a map (``ev.geo`` and ``ev.geo_fixes``
    set); atomically (nothing is left on an error). Returns the messages sent per topic."""
    from youbotloc.views.writer import McapViews

    if ev.geo is None or ev.fused is None or len(ev.geo_fixes) != len(ev.rows):
        raise ValueError("write_views: an evaluation with a map is needed")
    lab = ds.labels
    t_all = np.asarray(lab["t_ns"], np.int64)[ev.rows]
    fallback = (ev.report.get("fallback") or {}).get("source")
    with McapViews(path, views_config(viewer)) as v:
        v.open(offline=True, t_base_cam=None)
        v.on_map(geometry, t_ns=int(t_all.min()) if len(t_all) else 0)
        for i, r in enumerate(ev.rows):
            t_ns = int(t_all[i])
            truth = _pose(ev.truth[i])
            if truth is not None:
                v.on_truth(t_ns, truth)
            fix = ev.geo_fixes[i]
            accepted = bool(np.isfinite(ev.geo[i]).all())
            verdict = "accepted" if accepted else str(fix.reason or "non_finite")
            frame = Frame(t_ns, "host_mono", int(r), read_image(ds.image_path(int(r))), "file")
            v.on_fix(frame, t_ns, fix, verdict)
            errors: dict[str, float] = {}
            paths: list[tuple[str, np.ndarray]] = [("cnn", ev.pred[i]), ("geometric", ev.geo[i]),
                                                   ("fused", ev.fused[i])]
            if not accepted:
                paths.append(("fallback", ev.fused[i]))
            for source, p in paths:
                pose = _pose(p)
                if pose is None:
                    continue
                v.on_pose(PoseEstimate(t_ns, "host_mono", pose.x, pose.y, pose.yaw,
                                       source=source, frame_seq=int(r)))
                if truth is not None and source != "fallback":
                    errors[topics.PATHS[source]] = math.hypot(pose.x - truth.x, pose.y - truth.y)
            v.on_status(t_ns, _status_line(int(r), str(lab["image"][r]), errors, verdict,
                                           fallback))
        v.close()
        sent: dict[str, Any] = dict(v.sent)
    return sent
