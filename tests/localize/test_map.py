"""Keyframe choice by 6-DoF viewpoint, and what ``map build`` may overwrite."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.localize import synth
from youbotloc.localize.config import MapConfig
from youbotloc.localize.errors import MapError
from youbotloc.localize.map import check_map_out, select_keyframes


def _rot_z(a: float) -> np.ndarray:  # about the optical axis: a roll
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_a_level_camera_gets_a_keyframe_per_heading_step() -> None:
    cfg = MapConfig(keyframe_dist_m=0.1, keyframe_angle_deg=8.0)
    # standing still and turning 1 degree a frame: 8 degrees between keyframes
    poses = [synth.camera(0.0, 0.0, math.radians(i)) for i in range(40)]
    assert select_keyframes(poses, cfg) == [0, 9, 18, 27, 36]
    # driving straight 2.1 cm a frame: a keyframe once 0.1 m is passed
    poses = [synth.camera(0.021 * i, 0.0, 0.0) for i in range(30)]
    assert select_keyframes(poses, cfg) == [0, 5, 10, 15, 20, 25]


def test_rolling_and_tilting_count_as_viewpoint_change() -> None:
    cfg = MapConfig(keyframe_dist_m=0.1, keyframe_angle_deg=8.0)
    base = synth.camera(0.0, 0.0, 0.0)
    rolled = []
    for i in range(40):  # the optical axis stays put; the image turns 1 degree a frame
        t = base.copy()
        t[:3, :3] = base[:3, :3] @ _rot_z(math.radians(i))
        rolled.append(t)
    assert select_keyframes(rolled, cfg) == [0, 9, 18, 27, 36]


def test_select_rows_add_keyframes_only_where_the_train_rows_have_none() -> None:
    cfg = MapConfig(keyframe_dist_m=0.1, keyframe_angle_deg=8.0)
    train = [synth.camera(0.0, 0.0, 0.0), synth.camera(1.0, 0.0, 0.0)]
    select = [synth.camera(0.05, 0.0, 0.0), synth.camera(0.5, 0.0, 0.0),
              synth.camera(1.0, 0.0, math.radians(20))]
    assert select_keyframes(select, cfg, taken=train) == [1, 2]


def test_overwrite_replaces_only_a_map(tmp_path: Path) -> None:
    m = tmp_path / "old.npz"
    synth.write_map(m, [(synth.camera(0.0, 0.0, 0.0), np.array([[2.0, 0.0, 0.5]] * 8),
                         np.zeros((8, 32), np.uint8), 0)])
    check_map_out(tmp_path / "new.npz", overwrite=False)
    with pytest.raises(MapError, match="already exists"):
        check_map_out(m, overwrite=False)
    check_map_out(m, overwrite=True)  # a map: may be replaced
    manifest = tmp_path / "manifest.json"
    manifest.write_text("{}")
    with pytest.raises(MapError, match="not a youbotloc map"):
        check_map_out(manifest, overwrite=True)
    with pytest.raises(MapError, match="is a folder"):
        check_map_out(tmp_path, overwrite=True)
    link = tmp_path / "link.npz"
    link.symlink_to(m)
    with pytest.raises(MapError, match="not a youbotloc map"):
        check_map_out(link, overwrite=True)
