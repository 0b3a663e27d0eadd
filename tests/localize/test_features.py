"""The ORB extractor's adaptive FAST threshold and its map-config keys."""

from __future__ import annotations

import numpy as np
import pytest

from youbotloc.config.parse import to_plain
from youbotloc.localize.config import MapConfig, map_config_from_header
from youbotloc.localize.errors import MapError
from youbotloc.localize.features import Extractor

W, H = 320, 200


def _two_contrasts() -> np.ndarray:
    """Random 8 px blocks: contrast 100 grey levels on the left half, 12 on the right (FAST
    at threshold 20 finds no corner on the right, at 7 it does)."""
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 2, (H // 8, W // 8)).astype(np.float64)
    img = np.kron(blocks, np.ones((8, 8)))
    out = np.where(img > 0, 170.0, 70.0)
    right = np.where(img > 0, 134.0, 122.0)
    out[:, W // 2:] = right[:, W // 2:]
    return out.astype(np.uint8)


def test_weak_cells_fall_back_to_the_lower_threshold() -> None:
    img = _two_contrasts()
    fixed = Extractor("orb", 400, (4, 2), (20, 20))
    xy, desc = fixed(img)
    assert len(xy) > 50 and len(desc) == len(xy)
    assert np.all(xy[:, 0] < W // 2 + 8)          # only the high-contrast half
    adaptive = Extractor("orb", 400, (4, 2), (20, 7))
    xy2, desc2 = adaptive(img)
    right = xy2[:, 0] > W // 2 + 8
    assert right.sum() > 50 and len(desc2) == len(xy2) <= 400
    # the strong half keeps its threshold-20 corners
    assert (xy2[:, 0] < W // 2 - 8).sum() > 50


def test_map_config_fast_keys() -> None:
    assert (MapConfig().fast_threshold, MapConfig().min_fast_threshold) == (20, 7)
    legacy = {k: v for k, v in to_plain(MapConfig()).items()
              if k not in ("fast_threshold", "min_fast_threshold", "normalize", "calibration",
                           "depth_edge_rel")}
    # a map written before the keys: one threshold of 10, no grey-level normalisation
    old = map_config_from_header(legacy)
    assert (old.fast_threshold, old.min_fast_threshold) == (10, 10)
    assert old.normalize == "none"
    assert map_config_from_header(to_plain(MapConfig())) == MapConfig()
    with pytest.raises(ValueError, match="fast"):
        MapConfig(fast_threshold=7, min_fast_threshold=20)
    with pytest.raises(MapError, match="n_features"):
        map_config_from_header({"n_features": 3})
