"""``youbotloc demo --quick``: every stage runs on the simulated youBot and reports honestly."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from tests.demo.conftest import QuickDemo
from youbotloc.config import loads_config
from youbotloc.errors import UsageError


@pytest.mark.slow
def test_quick_demo_runs_every_stage(quick_demo: QuickDemo) -> None:
    """The default: stereo recording, a map from the fit rows, and the live stage with CNN +
    map + fusion; the table shows every path and wall-clock compute times."""
    out, text = quick_demo.out, quick_demo.text
    for stage in ("arm-pose go viewing", "record", "dataset build", "train", "map build",
                  "evaluate", "run (CNN + map + fusion)"):
        assert f"== {stage}" in text
    report = json.loads((out / "demo.json").read_text())
    assert [s["name"] for s in report["stages"]][0] == "arm-pose go viewing"
    for key in ("session", "dataset", "model", "evaluation", "map", "config"):
        assert (quick_demo.cwd / report["artefacts"][key]).exists(), key
    assert (out / "dataset" / "trajectory.png").is_file()
    assert (out / "evaluation" / "report.json").is_file()
    # both eyes were recorded and the dataset carries them with the intrinsics
    assert any((out / "session" / "right").iterdir())
    manifest = json.loads((out / "dataset" / "manifest.json").read_text())
    assert manifest["stereo"]["baseline_m"] > 0 and manifest["intrinsics"]["fx"] > 0
    assert report["map"]["keyframes"] > 0 and len(report["map"]["sha256"]) == 64
    # the youBot PC's clock was measured and the fit found the simulated offset and drift
    # (350 ms and 20 ppm: the sim section's defaults), compared at one instant
    ts = report["timesync"]
    assert ts["measurements"] > 10
    assert abs(ts["fitted_offset_ms"] - 350.0) < 50.0  # the offset drifts by 20 ppm
    assert abs(ts["true_drift_ppm"] - 20.0) < 1e-3
    assert abs(ts["fitted_drift_ppm"] - 20.0) < 2.0
    assert abs(ts["offset_error_ms"]) < 0.1  # the simulated NTP link is symmetric
    live = {le["source"]: le for le in report["live"]}
    assert live["cnn"]["count"] > 10 and live["fused"]["count"] > live["cnn"]["count"]
    # compute time is wall clock even though the world runs in virtual time
    assert live["cnn"]["compute_ms_mean"] > 0.0
    assert report["live_summary"]["geometric_attempts"] > 0
    geo_counts = report["live_summary"]["geometric_rejected"]
    accepted = report["live_summary"]["geometric"]
    assert accepted + sum(geo_counts.values()) >= report["live_summary"]["geometric_attempts"]
    for le in report["live"]:
        assert math.isfinite(le["pos_mean_m"]) and le["count"] > 0, le
    # The quick run's CNN is barely trained (its errors mean nothing, the table says so), but
    # the geometric fixes come from a stereo map of the same simulated room: centimetres on the
    # test rows. Live, the robot drives on past the short recording, out of the mapped stretch,
    # so few live frames are accepted (0 to a handful, depending on the route's phase); every
    # one accepted must be a true fix, and fusing odometry never makes the CNN's error worse.
    assert report["offline"]["geometric (no prior)"]["pos_mean_m"] < 0.1
    geo_live = live.get("geometric")
    assert geo_live is None or geo_live["pos_mean_m"] < 0.1, geo_live
    assert live["fused"]["pos_mean_m"] <= 1.05 * live["cnn"]["pos_mean_m"]
    ev = report["evaluation"]
    assert ev["split"] == "time_block" and ev["model"]["frames"] > 20
    assert "lookup_thumbnails_32x24" in ev["baselines"]
    fb = ev["fallback"]["source"]
    assert fb in ("cnn", "retrieval")  # whichever did best on the select rows
    assert set(report["offline"]) == {"CNN", "geometric (no prior)",
                                      f"published (fix, else {fb})"}
    assert report["map"]["calibration"]["status"] in ("calibrated", "conservative")
    assert report["map"]["offline"]["frames"] == ev["model"]["frames"]
    for row in ("offline CNN", "offline geometric (no prior)", "offline lookup baseline",
                "live cnn (CNN + map + fusion)", "live fused (CNN + map + fusion)"):
        assert row in text
    # the compute column is wall-clock time, never virtual time's 0.0 ms (60.0 ms is fine)
    cnn_row = text.split("live cnn (CNN + map + fusion)")[1].split("\n")[0][:-10]
    assert not re.search(r"(?<![\d.])0\.0 ms", cnn_row), cnn_row
    assert "too little data" in text  # the quick run says its errors mean nothing


def test_format_report_shows_every_path_with_p95_and_share(tmp_path: Path) -> None:
    """The table from a hand-made report: values placed in the right columns."""
    import numpy as np

    from youbotloc.demo import DemoReport, DemoSettings, LiveErrors, PathErrors, format_report

    # positions 0.01..0.10 m: mean 0.055, median 0.055, p95 (linear) 0.09 + 0.55 * 0.01 =
    # 0.0955; yaw all 1 deg; within 5 cm and 5 deg: 0.01..0.05, 5 of 10
    pos = np.arange(1, 11) / 100.0
    e = PathErrors.of(pos, np.ones(10))
    assert (e.pos_mean_m, e.pos_median_m) == (pytest.approx(0.055), pytest.approx(0.055))
    assert e.pos_p95_m == pytest.approx(0.0955) and e.within_5cm_5deg == pytest.approx(0.5)
    r = DemoReport(out=tmp_path, settings=DemoSettings.full())
    r.offline["CNN"] = e
    r.offline["geometric (no prior)"] = PathErrors.of(pos[:4], np.ones(4), asked=10)
    r.live.append(LiveErrors(True, "geometric", 10, 0.055, 0.055, 1.0, 15.0, 80.0, 0, e, 41.5,
                             True))
    text = format_report(r)
    line = next(ln for ln in text.splitlines() if "live geometric (CNN + map + fusion)" in ln)
    assert "0.055m" in line and "0.095m" in line and "50%" in line and "41.5 ms" in line
    geo = next(ln for ln in text.splitlines() if "offline geometric" in ln)
    assert "(40% of frames)" in geo


def test_demo_refuses_real_hardware_and_existing_output(tmp_path: Path) -> None:
    from youbotloc.demo import DemoSettings, demo_config, run_demo

    cfg = loads_config("camera:\n  plugin: v4l2\n", "robot.yaml")
    with pytest.raises(UsageError, match="simulated robot only.*camera is 'v4l2'"):
        demo_config(cfg, DemoSettings.quick())
    (tmp_path / "x").write_text("keep me")
    with pytest.raises(UsageError, match="not empty"):
        run_demo(tmp_path, DemoSettings.quick())
    assert (tmp_path / "x").read_text() == "keep me"
