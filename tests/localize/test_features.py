"""The extractor: ORB's adaptive FAST threshold and its map-config keys, and the feature
kinds as registry plugins."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from tests.fakes.entry_points import install
from youbotloc import registry
from youbotloc.config.parse import to_plain
from youbotloc.localize.config import MapConfig, map_config_from_header
from youbotloc.localize.errors import MapError
from youbotloc.localize.features import Extractor, FeatureKind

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


# -- feature kinds are registry plugins ------------------------------------------------------

@dataclass(frozen=True)
class WideOrbConfig:
    """A third-party kind's own params."""

    patch: int = field(default=31, metadata={"min": 5, "max": 101})


class WideOrbFeatures(FeatureKind):
    """ORB with a patch (and border) of ``patch`` pixels, from another package."""

    Config = WideOrbConfig

    def __init__(self, config: WideOrbConfig, n: int, fast: tuple[int, int]) -> None:
        super().__init__(config, n, fast)
        self.detector = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=3 * n, fastThreshold=fast[0], edgeThreshold=config.patch,
            patchSize=config.patch)


def _texture() -> np.ndarray:
    rng = np.random.default_rng(3)
    blocks = rng.integers(0, 256, (H // 8, W // 8)).astype(np.uint8)
    return np.kron(blocks, np.ones((8, 8), np.uint8))


def test_an_unknown_kind_is_one_clear_error() -> None:
    with pytest.raises(MapError,
                       match=r"^unknown feature kind 'surf' \(kinds: orb, sift, akaze\)$"):
        Extractor("surf", 500)
    assert MapConfig(features="surf").features == "surf"  # a plugin may add it: checked on use


@pytest.mark.skipif(hasattr(cv2, "AKAZE_create"), reason="this OpenCV build has AKAZE")
def test_akaze_without_opencv_support_says_so() -> None:
    with pytest.raises(MapError, match=r"^features akaze: this OpenCV build has no AKAZE"):
        Extractor("akaze", 500)
    info = {i.name: i for i in registry.available("features")}
    assert info["orb"].available and info["sift"].available and not info["akaze"].available


def test_each_kind_describes_with_its_descriptor() -> None:
    # ORB: 32-byte binary (Rublee et al. 2011), SIFT: 128 floats (Lowe 2004), Hamming / L2
    for kind, size, dtype, norm in (("orb", 32, np.uint8, cv2.NORM_HAMMING),
                                    ("sift", 128, np.float32, cv2.NORM_L2)):
        ext = Extractor(kind, 300)
        xy, desc = ext(_texture())
        assert len(xy) > 50 and desc.shape == (len(xy), size) and desc.dtype == dtype
        assert ext.norm == norm
        empty = ext.empty_descriptors()
        assert empty.shape == (0, size) and empty.dtype == dtype


def test_a_third_party_kind_plugs_in_with_one_entry_point(
        monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, "features", "wide_orb", f"{__name__}:WideOrbFeatures")
    assert "wide_orb" in registry.names("features")
    img = _texture()
    xy, desc = Extractor("wide_orb", 300, params={"patch": 41})(img)
    assert len(xy) > 20 and desc.shape == (len(xy), 32)
    # ORB keeps no keypoint within its border of the image edge: 41 px here, 19 built in
    margin = np.minimum(np.minimum(xy[:, 0], W - 1 - xy[:, 0]),
                        np.minimum(xy[:, 1], H - 1 - xy[:, 1]))
    assert margin.min() >= 40
    xy19, _ = Extractor("orb", 300)(img)
    near = np.minimum(np.minimum(xy19[:, 0], W - 1 - xy19[:, 0]),
                      np.minimum(xy19[:, 1], H - 1 - xy19[:, 1]))
    assert near.min() < 40
    with pytest.raises(MapError, match=r"^features 'wide_orb': params\.patch: must be >= 5, "
                                       r"got 2$"):
        Extractor("wide_orb", 300, params={"patch": 2})
