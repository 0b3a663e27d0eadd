"""End to end with a tiny *trained* model on the simulated robot: poses arrive on the JSON-lines
sink and the fake ROS 2 publisher, and they actually localise (fused better than chance)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.fakes import rclpy_pub
from youbotloc.config import loads_config
from youbotloc.infer.runtime import run_live
from youbotloc.registry import DeviceContext
from youbotloc.sim.world import get_world
from youbotloc.types import PoseEstimate

pytestmark = pytest.mark.timeout(120)

MODEL = Path(__file__).with_name("data") / "sim_tiny.pt"


def test_trained_model_localises_on_the_simulated_robot(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    ros = rclpy_pub.install(monkeypatch)
    model = tmp_path / MODEL.name  # the runtime exports model.onnx beside it: not in the tree
    model.write_bytes(MODEL.read_bytes())
    out = tmp_path / "poses.jsonl"
    cfg = loads_config(f"""
camera: {{plugin: sim, params: {{fps: 30, scale: 0.125}}}}
sinks:
  - {{plugin: jsonl, params: {{path: {out}}}}}
  - {{plugin: ros2}}
runtime: {{fusion: {{odom_rate_hz: 25}}}}
""", "e2e.yaml")
    ctx = DeviceContext.for_config(cfg)
    got: list[PoseEstimate] = []
    s = run_live(cfg, ctx, model, seconds=6, on_pose=got.append)
    world = get_world(ctx)
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(rows) == s.poses + s.fused and s.poses >= 170 and s.fused >= 140
    assert len(ros.published["youbotloc/pose"]) == s.fused
    assert len(ros.published["youbotloc/pose_raw"]) == s.poses

    def err(source: str) -> float:
        e = [np.hypot(p.x - world.base_pose(p.t_ns).x, p.y - world.base_pose(p.t_ns).y)
             for p in got if p.source == source]
        return float(np.mean(e))
    # 0.16 m / 0.14 m when generated; a random network is about 3 m off on this route
    cnn, fused = err("cnn"), err("fused")
    assert cnn < 0.6, f"CNN error {cnn:.2f} m: regenerate {MODEL.name} (see data/make_sim_tiny.py)"
    assert fused < 0.6 and fused < 1.2 * cnn
