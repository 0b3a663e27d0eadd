"""``youbotloc sim``: runs the simulated robot in virtual time, prints state, writes a snapshot."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from youbotloc.cli import main


def small_config(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text("camera:\n  plugin: sim\n  params: {scale: 0.25, fps: 10}\n" + extra)
    return p


def test_sim_prints_state_and_writes_a_snapshot(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    snap = tmp_path / "frame.png"
    cfg = small_config(tmp_path)
    assert main(["-c", str(cfg), "sim", "--seconds", "3", "--snapshot", str(snap)]) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(lines) == 3
    for word in ("true", "odom", "drift", "arm", "fps", "remote clock +350"):
        assert word in lines[-1]
    img = cv2.imread(str(snap))
    assert img is not None and img.shape == (94, 168, 3)
    # refuses to overwrite unless forced
    assert main(["-c", str(cfg), "sim", "--seconds", "1", "--snapshot", str(snap)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["-c", str(cfg), "sim", "--seconds", "1", "--snapshot", str(snap),
                 "--force"]) == 0


def test_sim_json_output_moves_along_the_route(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    cfg = small_config(tmp_path, "sim: {remote_clock_offset_s: -0.5, remote_clock_drift_ppm: 0}\n")
    assert main(["-c", str(cfg), "sim", "--seconds", "6", "--interval", "2", "--json"]) == 0
    states = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert [s["t_s"] for s in states] == [2.0, 4.0, 6.0]
    assert states[-1]["true"]["x"] > states[0]["true"]["x"] > 0
    assert states[-1]["camera"]["fps"] == pytest.approx(10, abs=0.5)
    assert states[-1]["remote_offset_ms"] == pytest.approx(-500.0)
    assert states[-1]["drift"]["xy_m"] < 0.2


def test_sim_needs_simulated_devices(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("base: {plugin: tmcl_serial}\n")
    assert main(["-c", str(cfg), "sim", "--seconds", "1"]) == 2
    assert "plugin: sim" in capsys.readouterr().err
    assert main(["sim", "--seconds", "0"]) == 2
