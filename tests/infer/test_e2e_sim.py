"""End to end on the simulated robot (virtual time): ``youbotloc run`` with a tiny model file,
poses on the JSON-lines sink and on the fake ROS 2 publisher, fused at the odometry rate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.fakes import rclpy_pub
from tests.infer.conftest import make_model_file
from youbotloc.cli import main

pytestmark = pytest.mark.timeout(120)

VIEWING = (2.9496, 0.65, -1.85, 3.25, 2.9234)


@pytest.fixture(scope="module")
def sim_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_model_file(tmp_path_factory.mktemp("sim") / "sim.pt", width=336, height=188,
                           input_size=(168, 94), arm_pose=VIEWING)


def write_cfg(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(f"""
camera:
  plugin: sim
  params: {{fps: 30, scale: 0.5}}
sinks:
  - plugin: jsonl
    params: {{path: {tmp_path / 'poses.jsonl'}}}
  - plugin: ros2
    params: {{topic: /youbot/pose, raw_topic: /youbot/pose_cnn}}
runtime:
  fusion: {{odom_rate_hz: 20}}
{extra}""")
    return p


def test_run_on_the_simulated_robot(tmp_path: Path, sim_model: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    ros = rclpy_pub.install(monkeypatch)
    cfg = write_cfg(tmp_path)
    summary = tmp_path / "summary.json"
    rc = main(["-c", str(cfg), "run", "--model", str(sim_model), "--seconds", "3",
               "--summary", str(summary)])
    assert rc == 0
    s = json.loads(summary.read_text())
    assert s["stop_reason"] == "time" and s["seconds"] == pytest.approx(3.0, abs=0.1)
    assert 80 <= s["poses"] <= 95  # 30 fps for 3 s of simulated time (+ the first frame)
    assert 55 <= s["fused"] <= 62  # 20 Hz odometry
    assert s["sink_dropped"] == 0 and s["guard_blocked"] == 0
    rows = [json.loads(x) for x in (tmp_path / "poses.jsonl").read_text().splitlines()]
    cnn = [r for r in rows if r["source"] == "cnn"]
    fused = [r for r in rows if r["source"] == "fused"]
    assert len(cnn) == s["poses"] and len(fused) == s["fused"]
    assert [r["frame_seq"] for r in cnn] == sorted({r["frame_seq"] for r in cnn})
    assert all(r["clock"] == "host_mono" for r in rows)
    ts = [r["t_ns"] for r in fused]
    assert ts == sorted(ts)
    assert len(ros.published["/youbot/pose"]) == s["fused"]
    assert len(ros.published["/youbot/pose_cnn"]) == s["poses"]
    assert ros.transforms and all(t.child_frame_id == "odom" for t in ros.transforms)
    assert ros.nodes[0].destroyed


def test_run_without_fusion_and_a_missing_model(tmp_path: Path, sim_model: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    rclpy_pub.install(monkeypatch)
    cfg = write_cfg(tmp_path)
    out = tmp_path / "only.jsonl"
    assert main(["-c", str(cfg), "run", "--model", str(sim_model), "--seconds", "1",
                 "--no-fusion", "--jsonl", str(out)]) == 0
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert rows and {r["source"] for r in rows} == {"cnn"}
    capsys.readouterr()
    assert main(["-c", str(cfg), "run", "--model", str(tmp_path / "none.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"youbotloc run: error: {tmp_path / 'none.pt'}: model file not found "
                   "(train one with 'youbotloc train' or set runtime.model)"]


def test_the_pose_guard_refuses_a_model_from_another_arm_pose(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other = make_model_file(tmp_path / "other.pt", width=336, height=188, input_size=(168, 94),
                            arm_pose=(2.9496, 1.1345, -2.5482, 1.7890, 2.9234))
    cfg = write_cfg(tmp_path)
    assert main(["-c", str(cfg), "run", "--model", str(other), "--seconds", "1",
                 "--jsonl", "-"]) == 2
    assert "arm-pose go viewing" in capsys.readouterr().err


class DuckSink:
    """A sink plugin that publishes but is no :class:`~youbotloc.interfaces.PoseSink`."""

    Config = None

    def __init__(self, cfg: object, ctx: object) -> None:
        pass

    def publish(self, pose: object) -> None:
        raise AssertionError("never called")


def test_a_sink_plugin_that_is_not_a_pose_sink_is_refused_at_start(
        tmp_path: Path, sim_model: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from youbotloc import registry
    monkeypatch.setitem(registry.BUILTINS["sink"], "duck", f"{__name__}:DuckSink")
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("camera: {plugin: sim}\nsinks:\n  - plugin: duck\n")
    assert main(["-c", str(cfg), "run", "--model", str(sim_model), "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # refused where the registry makes it (registry.load_device), naming the file and line
    assert len(err) == 1
    assert err[0].startswith("youbotloc run: error: ") and err[0].endswith(
        "robot.yaml:3: sinks[0].plugin: sink plugin 'duck' (tests.infer.test_e2e_sim.DuckSink) "
        "does not implement youbotloc.interfaces.PoseSink: subclass it")
