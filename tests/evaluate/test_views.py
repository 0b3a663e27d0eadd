"""``evaluate --map`` writes ``evaluation.mcap``: read back with the ``mcap`` reader, every topic
with the views' schema, one image per test row at its own time, and the errors in it equal
``predictions.csv``'s, recomputed from the truth and the poses in the file."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.evaluate.test_model_refusals import _plan
from tests.fakes.map_localizer import KEYFRAMES, FakeLocalizer
from youbotloc.cli import main
from youbotloc.dataset.format import Dataset
from youbotloc.evaluate.model import evaluate
from youbotloc.localize.api import PlaceCheck
from youbotloc.types import Pose2D

pytest.importorskip("foxglove")
mcap_io = pytest.importorskip("tests.views.mcap_io")

#: the topics an evaluation never writes: it has no odometry
NOT_WRITTEN = {"/pose/odom", "/trail/odom"}


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def fake_map(tiny_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> FakeLocalizer:
    """Every third test row accepted 2 cm off (with inliers to draw and two places verified),
    the others refused with a retrieval fallback 5 cm off in y."""
    from youbotloc.localize.localizer import MapLocalizer
    ds = Dataset.open(tiny_dataset)
    sp = ds.split("time_block")
    answers, _ = _plan(ds, sp.test)
    lab = ds.labels
    uv = np.array([[10.0, 12.0], [30.5, 20.0], [50.0, 40.0]], np.float32)
    places = (PlaceCheck(0, 40, 20), PlaceCheck(1, 30, 8))
    answers = [dataclasses.replace(a, inlier_uv=uv, places=places, keyframe=0) if a.accepted
               else dataclasses.replace(
                   a, fallback=Pose2D(float(lab["x_m"][r]), float(lab["y_m"][r]) + 0.05,
                                      math.radians(float(lab["yaw_deg"][r]))),
                   fallback_source="retrieval", matches=12)
               for a, r in zip(answers, sp.test)]
    cal = {"status": "conservative", "reason": "a fake map",
           "fallback": {"retrieval": {"rows": 9, "mean_m": 1e-4, "mean_deg": 0.1,
                                      "median_m": 1e-4}}}
    fake = FakeLocalizer(sp.fit_rows, answers, ds.manifest_hash, calibration=cal)
    monkeypatch.setattr(MapLocalizer, "open", classmethod(lambda cls, p, **kw: fake))
    return fake


def test_the_file_holds_every_frame_and_its_errors_equal_the_csv(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path, fake_map: FakeLocalizer,
        capsys: pytest.CaptureFixture[str]) -> None:
    from youbotloc.views.topics import TOPICS
    out = tmp_path / "e"
    assert main(["evaluate", str(tiny_model), str(tiny_dataset), "--map", "lab.map", "--out",
                 str(out), "--no-plots", "--viewer-jpeg-quality", "90"]) == 0
    assert f"views: {out / 'evaluation.mcap'}" in capsys.readouterr().out
    got = mcap_io.read_back(out / "evaluation.mcap")
    assert set(got) == {t.name for t in TOPICS} - NOT_WRITTEN
    for topic in TOPICS:  # each topic's schema, and one message of each decoded by it
        if topic.name in got:
            schema, channel, msg = got[topic.name][0]
            assert (schema.name, channel.message_encoding) == (topic.schema, topic.encoding)
            assert mcap_io.decode(schema.name, schema.encoding, schema.data, msg.data) is not None

    ds = Dataset.open(tiny_dataset)
    test = ds.split("time_block").test
    t_rows = [int(t) for t in ds.labels["t_ns"][test]]
    rows = _csv(out / "predictions.csv")
    assert [int(r["row"]) for r in rows] == [int(i) for i in test]
    # one image per test row, at the row's own time, the size the dataset stores
    images = mcap_io.decoded(got["/camera/image"])
    assert [t for t, _ in images] == t_rows
    import cv2
    first = cv2.imdecode(np.frombuffer(images[0][1].data, np.uint8), cv2.IMREAD_COLOR)
    assert first is not None and first.shape[1::-1] == ds.image_size
    # the map once, at the first frame's time (not at 0: the file spans the test rows)
    assert [t for t, _ in mcap_io.decoded(got["/map/scene"])] == [min(t_rows)]
    scene = mcap_io.decoded(got["/map/scene"])[0][1]
    assert len(scene.entities[0].arrows) == len(KEYFRAMES)

    def poses(topic: str) -> dict[int, tuple[float, float, float]]:
        return {t: mcap_io.planar(m.pose) for t, m in mcap_io.decoded(got[topic])}
    truth, cnn, fix, fused, fallback = (poses(f"/pose/{p}") for p in
                                        ("truth", "cnn", "fix", "fused", "fallback"))
    errors: dict[tuple[str, int], dict[str, Any]] = {
        (e["source"], t): e for t, e in mcap_io.decoded(got["/eval/error"])}

    def check(path: str, pose: dict[int, tuple[float, float, float]], t: int,
              pos_cell: str, yaw_cell: str) -> None:
        """The error recomputed from the file's truth and pose, against the CSV's cells
        (4 and 3 decimals) and the file's own /eval/error."""
        (x, y, yaw), (tx, ty, tyaw) = pose[t], truth[t]
        d = math.hypot(x - tx, y - ty)
        dyaw = abs(math.degrees(math.atan2(math.sin(yaw - tyaw), math.cos(yaw - tyaw))))
        assert d == pytest.approx(float(pos_cell), abs=6e-5)
        assert dyaw == pytest.approx(float(yaw_cell), abs=6e-3)
        assert errors[(path, t)]["error_m"] == pytest.approx(d, abs=1e-9)
        assert errors[(path, t)]["error_deg"] == pytest.approx(dyaw, abs=1e-6)

    for r, t in zip(rows, t_rows):
        assert truth[t][:2] == pytest.approx((float(r["x_m"]), float(r["y_m"])), abs=6e-5)
        check("cnn", cnn, t, r["pos_err_m"], r["yaw_err_deg"])
        check("fused", fused, t, r["fused_pos_err_m"], r["fused_yaw_err_deg"])
        if r["geo_accepted"] == "1":
            check("fix", fix, t, r["geo_pos_err_m"], r["geo_yaw_err_deg"])
            assert t not in fallback
        else:  # refused: no fix; the fallback the fused answer took, 5 cm off in y
            assert t not in fix and r["fused_source"] == "retrieval"
            check("fallback", fallback, t, r["fused_pos_err_m"], r["fused_yaw_err_deg"])
            assert float(r["fused_pos_err_m"]) == pytest.approx(0.05, abs=1e-4)

    # each frame's verdict and its matches: inliers drawn on accepted frames, the reason else
    status = [s for _, s in mcap_io.decoded(got["/localize/status"])]
    assert [s["verdict"] for s in status] == [
        "accepted" if r["geo_accepted"] == "1" else r["geo_reason"] for r in rows]
    marks = [m for _, m in mcap_io.decoded(got["/localize/matches"])]
    for m, r in zip(marks, rows):
        if r["geo_accepted"] == "1":
            assert [(p.x, p.y) for p in m.points[0].points] == [(10.0, 12.0), (30.5, 20.0),
                                                                  (50.0, 40.0)]
        else:
            assert not m.points and m.texts[0].text.startswith(r["geo_reason"] + ":")
    candidates = [c for _, c in mcap_io.decoded(got["/localize/candidates"])]
    assert {len(c.poses) for c, r in zip(candidates, rows) if r["geo_accepted"] == "1"} == {2}
    lines = [m.message for _, m in mcap_io.decoded(got["/status"])]
    assert lines[0].startswith(f"row {rows[0]['row']} {rows[0]['image']}: ")


def test_off_on_asking_and_the_missing_sdk(tiny_model: Path, tiny_dataset: Path,
                                          tmp_path: Path, fake_map: FakeLocalizer,
                                          monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str],
                                          caplog: pytest.LogCaptureFixture) -> None:
    import youbotloc.views.topics as topics
    base = ["evaluate", str(tiny_model), str(tiny_dataset), "--no-plots"]
    # without --map there is nothing to show, and --mcap says so before any work
    assert main([*base, "--out", str(tmp_path / "a"), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "need --map" in capsys.readouterr().err and not (tmp_path / "a").exists()
    ev = evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "b", plots=False)
    assert ev.views is None and not (tmp_path / "b" / "evaluation.mcap").exists()
    # --no-views: none
    fake_map.answers = fake_map.answers * 4
    assert main([*base, "--map", "lab.map", "--out", str(tmp_path / "c"), "--no-views"]) == 0
    assert not (tmp_path / "c" / "evaluation.mcap").exists()
    # a file of one's choosing
    assert main([*base, "--map", "lab.map", "--out", str(tmp_path / "d"), "--mcap",
                 str(tmp_path / "elsewhere" / "run1.mcap")]) == 0
    assert (tmp_path / "elsewhere" / "run1.mcap").is_file()
    assert not (tmp_path / "d" / "evaluation.mcap").exists()
    # without the SDK: the default is skipped with a warning, an asked-for file refused
    monkeypatch.setattr(topics, "sdk_problem", lambda: "the Foxglove views need foxglove-sdk, "
                        "which is not installed: pip install 'youbotloc[viewer]'")
    caplog.clear()
    assert main([*base, "--map", "lab.map", "--out", str(tmp_path / "f")]) == 0
    assert any("evaluation.mcap not written" in r.message and "youbotloc[viewer]" in r.message
               for r in caplog.records if r.levelname == "WARNING")
    assert (tmp_path / "f" / "report.json").is_file()
    assert not (tmp_path / "f" / "evaluation.mcap").exists()
    assert main([*base, "--map", "lab.map", "--out", str(tmp_path / "g"), "--mcap",
                 str(tmp_path / "g.mcap")]) == 2
    err_lines = [e for e in capsys.readouterr().err.splitlines() if "error" in e]
    assert len(err_lines) == 1 and "pip install 'youbotloc[viewer]'" in err_lines[0]
    assert not (tmp_path / "g").exists() and not (tmp_path / "g.mcap").exists()
