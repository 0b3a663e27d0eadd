"""The runtime on a replayed camera (image folder, lockstep): every frame once, then a clean end."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from youbotloc.cli import main

pytestmark = pytest.mark.timeout(120)

MODEL = Path(__file__).with_name("data") / "sim_tiny.pt"


@pytest.mark.parametrize("overlap", [True, False])
def test_replayed_frames_are_each_processed_once(tmp_path: Path, overlap: bool) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(12):
        cv2.imwrite(str(frames / f"{i:04d}.png"), rng.integers(0, 255, (47, 84, 3), np.uint8))
    model = tmp_path / "m.pt"
    model.write_bytes(MODEL.read_bytes())
    out = tmp_path / "poses.jsonl"
    cfg = tmp_path / "replay.yaml"
    cfg.write_text(f"""
camera: {{plugin: replay, params: {{path: {frames}, realtime: false}}}}
runtime:
  overlap: {str(overlap).lower()}
  pose_guard: {{mode: "off"}}
  fusion: {{enabled: false}}
""")
    summary = tmp_path / "s.json"
    assert main(["-c", str(cfg), "run", "--model", str(model), "--jsonl", str(out),
                 "--summary", str(summary)]) == 0
    s = json.loads(summary.read_text())
    assert s["stop_reason"] == "end of input"
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["frame_seq"] for r in rows] == list(range(12))
    assert s["poses"] == 12 and s["dropped_stale"] == 0
