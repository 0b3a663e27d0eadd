"""The whole map path on a generated RGB-D sequence that is not clean (hand-held, Kinect-type
depth noise and edge holes, depth not registered to colour, lens distortion, motion blur,
exposure steps: tests/fakes/rgbd_scene.py), through the commands a user runs.

The gates learnt from the select rows fix at least 95 % of the test rows with no wrong fix,
where the conservative (simulator-made) gates do not. Expected poses are the generator's own
camera poses, not anything the localizer computed.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.fakes.rgbd_scene import RgbdSequence, write_rgbd_sequence
from youbotloc.cli import main
from youbotloc.config.localize import Gates
from youbotloc.dataset.format import Dataset
from youbotloc.geometry import camera_planar

PATTERN = "train:140,select:20,skip:10,test:30"


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("rgbd")
    seq = write_rgbd_sequence(root / "tum", 600, width=320, height=240)
    ds = root / "ds"
    assert main(["dataset", "import", "--tum-rgbd", str(seq.root), "--out", str(ds),
                 "--intrinsics", seq.intrinsics_arg, "--distortion", seq.distortion_arg,
                 "--depth-to-color", str(seq.extrinsic_path), "--split-pattern", PATTERN,
                 "--no-plot"]) == 0
    mp = root / "map.npz"
    assert main(["map", "build", str(ds), "--out", str(mp)]) == 0
    return {"seq": seq, "ds": ds, "map": mp, "root": root}


def _localize(built: dict, capsys: pytest.CaptureFixture[str], *flags: str) -> dict:
    capsys.readouterr()
    assert main(["map", "localize", str(built["map"]), str(built["ds"]), "--json",
                 *flags]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_import_keeps_the_calibration(built: dict) -> None:
    seq: RgbdSequence = built["seq"]
    ds = Dataset.open(built["ds"])
    assert ds.distortion == pytest.approx(seq.distortion)
    t = ds.t_color_depth
    assert t is not None and np.allclose(t, seq.t_color_depth)


def test_calibrated_gates_fix_the_test_rows_where_the_conservative_ones_do_not(
        built: dict, capsys: pytest.CaptureFixture[str]) -> None:
    cal = _localize(built, capsys)
    assert cal["calibration"]["status"] == "calibrated", cal["calibration"].get("reason")
    n = cal["frames"]
    assert n >= 60
    assert cal["accepted"] >= 0.95 * n, cal["rejected"]
    assert cal["wrong_fixes"] == 0
    # the published pose (fix, else fallback) covers every row
    assert cal["published"]["frames"] == n
    g = Gates()
    cons = _localize(built, capsys, "--min-inliers", str(g.min_inliers), "--min-inlier-share",
                     str(g.min_inlier_share), "--max-reproj-px", str(g.max_reproj_px),
                     "--min-inlier-cells", str(g.min_inlier_cells), "--ransac-px",
                     str(g.ransac_px), "--min-matches", str(g.min_matches))
    assert cons["gates"]["min_inliers"] == g.min_inliers
    assert cons["accepted"] < 0.95 * n, cons["accepted"]
    assert cons["accepted"] < cal["accepted"]


def test_accepted_fixes_against_the_generators_own_poses(built: dict) -> None:
    """Fixes compared with the generator's colour-camera poses, not with the labels."""
    from youbotloc.evaluate.map import localize_rows
    from youbotloc.localize.localizer import MapLocalizer
    seq: RgbdSequence = built["seq"]
    ds = Dataset.open(built["ds"])
    rows = ds.split("time_block").test[::3]
    loc = MapLocalizer.open(built["map"])
    fixes = localize_rows(loc, ds, rows)
    t_ns = ds.labels["t_ns"]
    errs = []
    for r, f in zip(rows, fixes):
        if not f.accepted:
            continue
        k = int(np.argmin(np.abs(seq.t_rgb_ns - t_ns[r])))
        assert abs(int(seq.t_rgb_ns[k]) - int(t_ns[r])) < 1_000_000
        want = camera_planar(seq.t_world_cam[k])
        assert f.pose is not None
        errs.append((math.hypot(f.pose.x - want.x, f.pose.y - want.y),
                     abs(math.degrees(math.remainder(f.pose.yaw - want.yaw, math.tau)))))
    e = np.array(errs)
    assert len(e) >= 0.9 * len(rows)
    assert e[:, 0].max() < 0.3 and e[:, 0].mean() < 0.05 and e[:, 1].mean() < 1.0


def test_map_info_prints_the_calibration(built: dict, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    capsys.readouterr()
    assert main(["map", "info", str(built["map"])]) == 0
    out = capsys.readouterr().out
    assert "gates calibrated on" in out and "margin 50 %" in out
    assert "select rows with these gates" in out and "curve (inlier gate" in out
    assert "retrieval fallback on the select rows" in out
    assert "lens distortion undistorted" in out
