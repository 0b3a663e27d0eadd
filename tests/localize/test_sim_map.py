"""End to end on the simulator: a stereo dataset, a map from its fit rows, the CLI, and the
3D sources against known geometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.fakes.entry_points import install
from tests.localize import synth
from tests.localize.test_features import WideOrbConfig
from youbotloc.dataset.format import Dataset
from youbotloc.evaluate.map import fix_stats, localize_rows
from youbotloc.localize import points3d
from youbotloc.localize.config import MapConfig
from youbotloc.localize.errors import MapError
from youbotloc.localize.localizer import MapLocalizer
from youbotloc.localize.map import build_map
from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("sim")
    ds_path = make_sim_dataset(root / "ds", SimDataSpec(
        frames=48, period_s=0.4, scale=0.5, split_pattern="train:5,test:1"))
    ds = Dataset.open(ds_path)
    split = ds.split("time_block")
    info = build_map(ds, split.fit_rows, root / "map.npz", split_kind="time_block",
                     config=MapConfig(n_features=600))
    return {"root": root, "ds": ds, "split": split, "info": info}


def test_sim_dataset_has_what_the_map_needs(sim: dict) -> None:
    ds = sim["ds"]
    assert ds.intrinsics is not None and ds.stereo_baseline_m == pytest.approx(0.12)
    assert ds.image_size == (336, 188) and ds.manifest["label_frame"] == "base"
    g = ds.geometry(3)
    assert g.right and g.t_map_cam is not None and (ds.root / g.right).is_file()


def test_stereo_map_localizes_test_rows_at_millimetres(sim: dict) -> None:
    ds, split, info = sim["ds"], sim["split"], sim["info"]
    assert info.keyframes >= 5 and info.points > 1000 and info.depth_source == "stereo"
    loc = MapLocalizer.open(info.path, expect_sha256=info.sha256)
    assert loc.label_frame == "base" and set(loc.rows) == set(split.fit_rows)
    rows = split.test
    fixes = localize_rows(loc, ds, rows)
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    s = fix_stats(fixes, truth)
    assert s["accepted"] >= 0.8 * len(rows), s
    assert s["wrong_fixes"] == 0
    assert s["accepted_errors"]["position_m"]["median"] < 0.01     # truth: the sim's own pose
    assert s["accepted_errors"]["yaw_deg"]["median"] < 0.5


def test_map_holding_test_rows_is_refused(sim: dict) -> None:
    ds = sim["ds"]
    path = sim["root"] / "all.npz"
    rows = np.arange(1, len(ds), 2)   # includes test rows 5, 11, ...
    build_map(ds, rows, path, config=MapConfig(n_features=300, keyframe_dist_m=0.5))
    loc = MapLocalizer.open(path)
    assert set(loc.rows) == set(rows)
    with pytest.raises(MapError, match="built from"):
        localize_rows(loc, ds, sim["split"].test)
    with pytest.raises(MapError, match="already exists"):
        build_map(ds, rows, path)


def test_cli_build_info_localize(sim: dict, capsys: pytest.CaptureFixture[str]) -> None:
    from youbotloc.cli import main

    out = sim["root"] / "cli.npz"
    ds = str(sim["ds"].root)
    assert main(["map", "build", ds, "--out", str(out), "--n-features", "300",
                 "--keyframe-dist", "0.4"]) == 0
    assert main(["map", "info", str(out)]) == 0
    assert "keyframes" in capsys.readouterr().out
    assert main(["map", "localize", str(out), ds, "--every", "2"]) == 0
    text = capsys.readouterr().out
    assert "wrong fixes" in text and "rejections by reason" in text
    assert main(["map", "build", ds, "--out", str(out)]) == 2          # exists
    assert "already exists" in capsys.readouterr().err
    out.write_bytes(b"PK\x03\x04 not really")
    assert main(["map", "info", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a valid map" in err and "\n" not in err


def test_cli_build_writes_the_map_as_a_scene(sim: dict, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """``map build --mcap``: the keyframes on /map/scene, the points on /map/points, read back
    with the mcap reader and compared with the map file's own arrays."""
    pytest.importorskip("foxglove")
    from tests.views.mcap_io import decoded, read_back
    from youbotloc.cli import main
    from youbotloc.views import topics

    ds = str(sim["ds"].root)
    out, scene = tmp_path / "m.npz", tmp_path / "scene" / "m.mcap"
    assert main(["map", "build", ds, "--out", str(out), "--n-features", "300",
                 "--keyframe-dist", "0.4", "--mcap", str(scene),
                 "--viewer-scene-max-points", "500"]) == 0
    assert f"scene: {scene}" in capsys.readouterr().out
    got = read_back(scene)
    assert set(got) == {"/map/scene", "/map/points"}
    for name, entries in got.items():
        schema, channel, _ = entries[0]
        want = topics.BY_NAME[name]
        assert (schema.name, channel.message_encoding, len(entries)) == (want.schema,
                                                                         want.encoding, 1)
    with np.load(out, allow_pickle=False) as z:  # the map file's arrays, read directly
        kf, xyz = z["kf_t_map_cam"], z["xyz"].astype(np.float32)
    arrows = decoded(got["/map/scene"])[0][1].entities[0].arrows
    assert len(arrows) == len(kf)
    for a, t in zip(arrows, kf):
        assert (a.pose.position.x, a.pose.position.y, a.pose.position.z) == pytest.approx(
            tuple(t[:3, 3]), abs=1e-9)
    cloud = decoded(got["/map/points"])[0][1]
    pts = np.frombuffer(cloud.data, np.float32).reshape(-1, 3)
    assert 0 < len(pts) <= 500 < len(xyz) and cloud.frame_id == "map"
    assert {tuple(p) for p in pts} <= {tuple(p) for p in xyz}
    # an existing scene, or no SDK: refused in one line before the build
    assert main(["map", "build", ds, "--out", str(tmp_path / "n.npz"), "--mcap",
                 str(scene)]) == 2
    assert "exists" in capsys.readouterr().err and not (tmp_path / "n.npz").exists()
    monkeypatch.setattr(topics, "sdk_problem", lambda: "the Foxglove views need foxglove-sdk, "
                        "which is not installed: pip install 'youbotloc[viewer]'")
    assert main(["map", "build", ds, "--out", str(tmp_path / "n.npz"), "--mcap",
                 str(tmp_path / "n.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert "youbotloc[viewer]" in err and "\n" not in err
    assert not (tmp_path / "n.npz").exists() and not (tmp_path / "n.mcap").exists()


def test_build_refuses_a_dataset_without_intrinsics(tmp_path: Path) -> None:
    from youbotloc.dataset.format import DatasetWriter, LabelRow

    img = tmp_path / "a.png"
    import cv2
    cv2.imwrite(str(img), np.zeros((10, 10, 3), np.uint8))
    with DatasetWriter(tmp_path / "ds") as w:
        w.add(LabelRow(w.add_image(img, "a.png"), 0, 0.0, 0.0, 0.0, "s", 0))
        w.write_manifest({"image": {"width": 10, "height": 10}})
    with pytest.raises(MapError, match="intrinsics"):
        build_map(Dataset.open(tmp_path / "ds"), np.array([0]), tmp_path / "m.npz")


def test_depth_image_points_are_exact() -> None:
    k = (synth.FX, synth.FY, synth.CX, synth.CY)
    depth = np.full((synth.H, synth.W), 2500, np.uint16)       # a wall 2.5 m ahead
    depth[:, :100] = 0                                         # no depth there
    xy = np.array([[335.5, 187.5], [500.0, 100.0], [50.0, 50.0]], np.float32)
    pts = points3d.from_depth(depth, 0.001, xy, k, 0.2, 10.0)
    assert np.allclose(pts[0], (0.0, 0.0, 2.5))
    assert np.allclose(pts[1], ((500.0 - 335.5) * 2.5 / 336.0, (100.0 - 187.5) * 2.5 / 336.0, 2.5))
    assert np.all(np.isnan(pts[2]))


def test_two_view_triangulation_is_exact() -> None:
    rng = np.random.default_rng(0)
    t_a = synth.camera(0.0, 0.0, 0.0)
    t_b = synth.camera(0.3, 0.05, math.radians(3))
    pts = synth.random_points(rng, 200, (0.0, 0.0))
    uv_a, ok_a = synth.project(t_a, pts)
    uv_b, ok_b = synth.project(t_b, pts)
    ok = ok_a & ok_b
    got = points3d.triangulate(uv_a[ok], uv_b[ok], t_a, t_b, synth.K, 0.2, 20.0)
    good = np.all(np.isfinite(got), axis=1)
    assert good.mean() > 0.6  # the rest: under 1 degree of parallax (forward motion)
    want = (pts[ok] - t_a[:3, 3]) @ t_a[:3, :3]                 # in camera a's frame
    assert np.allclose(got[good], want[good], atol=1e-6)


def test_priors_through_localize_rows(sim: dict) -> None:
    from youbotloc.types import Pose2D

    ds, split, info = sim["ds"], sim["split"], sim["info"]
    loc = MapLocalizer.open(info.path)
    rows = split.test[:4]
    lab = ds.labels
    near = [Pose2D(float(lab["x_m"][i]) + 0.05, float(lab["y_m"][i]),
                   math.radians(float(lab["yaw_deg"][i]))) for i in rows]
    far = [Pose2D(p.x + 50.0, p.y, p.yaw) for p in near]
    good = localize_rows(loc, ds, rows, priors=near)
    assert sum(f.accepted for f in good) >= 3
    bad = localize_rows(loc, ds, rows, priors=list(far))
    assert all(f.reason == "no_candidates" and f.pose is None for f in bad)
    with pytest.raises(MapError, match="priors"):
        localize_rows(loc, ds, rows, priors=near[:2])


def test_mono_map_by_triangulation(sim: dict) -> None:
    """No right eye used: points triangulated between posed neighbouring fit frames."""
    ds, split = sim["ds"], sim["split"]
    info = build_map(ds, split.fit_rows, sim["root"] / "mono.npz",
                     config=MapConfig(n_features=600, depth_source="mono", min_points=30))
    assert info.depth_source == "mono" and info.points > 500
    # at 336 x 188 only about 50 points per keyframe triangulate: relaxed gates for them
    from youbotloc.localize.config import LocalizerConfig
    loc = MapLocalizer.open(info.path, config=LocalizerConfig(
        min_matches=10, min_inliers=8, min_inlier_share=0.2, min_inlier_cells=0.1))
    rows = split.test
    fixes = localize_rows(loc, ds, rows)
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    s = fix_stats(fixes, truth)
    assert s["accepted"] >= 2 and s["wrong_fixes"] == 0, s
    assert s["accepted_errors"]["position_m"]["median"] < 0.05


def test_a_feature_kinds_params_are_built_into_the_map_and_used_by_its_queries(
        sim: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """``map.feature_params`` reaches the kind's ``Config`` when the map is built, is stored
    in the map, and describes the queries as the map was described."""
    install(monkeypatch, "features", "wide_orb", "tests.localize.test_features:WideOrbFeatures")
    ds = sim["ds"]
    path = sim["root"] / "wide.npz"
    rows = sim["split"].fit_rows
    build_map(ds, rows, path, config=MapConfig(features="wide_orb", feature_params={"patch": 41},
                                              n_features=300, keyframe_dist_m=0.5))
    loc = MapLocalizer.open(path)
    try:
        assert loc.map_config.feature_params == {"patch": 41}
        assert loc._ext.features.config == WideOrbConfig(patch=41)
        fixes = localize_rows(loc, ds, sim["split"].test[:10])
        assert sum(f.accepted for f in fixes) >= 5
    finally:
        loc.close()
    with pytest.raises(MapError, match=r"params\.patch: must be >= 5"):
        build_map(ds, rows, sim["root"] / "bad.npz",
                  config=MapConfig(features="wide_orb", feature_params={"patch": 2}))
    assert not (sim["root"] / "bad.npz").exists()
