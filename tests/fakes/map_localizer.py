"""A map localizer that speaks the :class:`~youbotloc.localize.localizer.MapLocalizer` API an
evaluation uses (the rows the map was built from, its hashes, calibration, gates, geometry)
and answers each ``localize`` call with the next planned :class:`GeometricFix`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.localize.api import GeometricFix, MapGeometry
from youbotloc.types import Pose2D

#: the fake map's keyframes (camera poses T_map_cam: at 1 m and 3 m along x, looking along
#: +x at 0.4 m) and points
KEYFRAMES = np.array([[[0, 0, 1, x], [-1, 0, 0, 0], [0, -1, 0, 0.4], [0, 0, 0, 1]]
                      for x in (1.0, 3.0)], np.float64)
POINTS = np.array([[5.0, y, z] for y in (-1.0, 0.0, 1.0) for z in (0.2, 1.2)], np.float64)


class FakeLocalizer:
    """Speaks the MapLocalizer API: the rows it was built from, and one planned answer per
    localize() call (localize_rows calls it in row order)."""

    def __init__(self, rows: np.ndarray, answers: list[GeometricFix], dataset_sha256: str,
                 label_frame: str = "camera", calibration: dict[str, Any] | None = None
                 ) -> None:
        from youbotloc.config.localize import Gates, LocalizerConfig
        self.config = LocalizerConfig()
        self.calibration = calibration or {}
        self.gates = Gates()
        self.rows = np.asarray(rows, np.int64)
        #: a map records the frame hashes of its rows (MapLocalizer.frame_hashes)
        self.frame_hashes: np.ndarray | None = None
        self.answers = list(answers)
        self.dataset_sha256 = dataset_sha256
        self.label_frame = label_frame
        self.path = Path("fake.map")
        self.sha256 = "f" * 64
        self.image_size = (64, 48)
        self.closed = False

    def localize(self, image_bgr: np.ndarray, *, prior: Pose2D | None = None,
                 prior_cov: np.ndarray | None = None) -> GeometricFix:
        return self.answers.pop(0)

    def close(self) -> None:
        self.closed = True

    def geometry(self) -> MapGeometry:
        return MapGeometry(KEYFRAMES.copy(), POINTS.copy())
