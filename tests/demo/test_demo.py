"""``youbotloc demo --quick``: every stage runs on the simulated youBot and reports honestly."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from youbotloc.cli import main
from youbotloc.config import loads_config
from youbotloc.errors import UsageError


@pytest.mark.slow
def test_quick_demo_runs_every_stage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for stage in ("arm-pose go viewing", "record", "dataset build", "train", "evaluate",
                  "run (fusion off)", "run (fusion on)"):
        assert f"== {stage}" in text
    report = json.loads((out / "demo.json").read_text())
    assert [s["name"] for s in report["stages"]][0] == "arm-pose go viewing"
    for key in ("session", "dataset", "model", "evaluation"):
        assert Path(report["artefacts"][key]).exists(), key
    assert (out / "dataset" / "trajectory.png").is_file()
    assert (out / "evaluation" / "report.json").is_file()
    # the youBot PC's clock was measured and the fit found the simulated offset and drift
    ts = report["timesync"]
    assert ts["measurements"] > 10
    assert abs(ts["fitted_offset_ms"] - 350.0) < 50.0  # the offset drifts by 20 ppm
    assert abs(ts["fitted_drift_ppm"] - 20.0) < 2.0
    # live poses with fusion off are raw CNN poses only; with fusion on there are fused ones
    live = {(le["fusion"], le["source"]): le for le in report["live"]}
    assert live[(False, "cnn")]["count"] > 10
    assert live[(True, "fused")]["count"] > live[(True, "cnn")]["count"]
    for le in report["live"]:
        assert math.isfinite(le["pos_mean_m"]) and le["pos_mean_m"] < 15.0
    ev = report["evaluation"]
    assert ev["split"] == "time_block" and ev["model"]["frames"] > 20
    assert "lookup_thumbnails_32x24" in ev["baselines"]
    assert "too little data" in text  # the quick run says its errors mean nothing


def test_demo_refuses_real_hardware_and_existing_output(tmp_path: Path) -> None:
    from youbotloc.demo import DemoSettings, demo_config, run_demo

    cfg = loads_config("camera:\n  plugin: v4l2\n", "robot.yaml")
    with pytest.raises(UsageError, match="simulated robot only.*camera is 'v4l2'"):
        demo_config(cfg, DemoSettings.quick())
    (tmp_path / "x").write_text("keep me")
    with pytest.raises(UsageError, match="not empty"):
        run_demo(tmp_path, DemoSettings.quick())
    assert (tmp_path / "x").read_text() == "keep me"
