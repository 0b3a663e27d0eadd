"""What the demo leaves for the next step: ``config.yaml`` (the set-up it ran with) and the
commands it prints, each run here as printed; the extras checked before the first stage."""

from __future__ import annotations

import hashlib
import logging
import os
import shlex
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import youbotloc
from tests.demo.conftest import QuickDemo
from youbotloc.config import DemoConfig, default_config, load_config
from youbotloc.errors import PluginError
from youbotloc.model.io import read_meta

NEXT = "next: each command works with what this demo made:"


def _printed_commands(text: str) -> list[str]:
    """The ``$ ...`` lines of the block the demo ends with."""
    assert NEXT in text, text[-2000:]
    block = text.split(NEXT, 1)[1]
    return [ln.strip()[2:] for ln in block.splitlines() if ln.strip().startswith("$ ")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _as_tested(argv: list[str]) -> list[str]:
    """The printed command with the changes this test makes, each for its reason."""
    argv = list(argv)
    if argv[3] == "run":
        argv[argv.index("--seconds") + 1] = "2"  # a short run: the command, not its length
        # the live view on (foxglove-sdk is in the test extra), on a free port: the shared
        # machine's 8765 may be taken
        argv[argv.index("--viewer") + 1] = str(_free_port())
    elif argv[3] == "train":
        argv += ["--epochs", "1"]  # one epoch shows the command works; four would take 20 s
    return argv


@pytest.mark.slow
def test_every_printed_command_runs_as_printed(quick_demo: QuickDemo) -> None:
    commands = _printed_commands(quick_demo.text)
    argvs = [shlex.split(c) for c in commands]
    # the demo wrote to ./demo-output: the commands name it as the user sees it
    assert all(a[:3] == ["youbotloc", "-c", "demo-output/config.yaml"] for a in argvs), commands
    assert [a[3] for a in argvs] == ["run", "train"], commands
    run_argv = argvs[0]
    assert run_argv[4:] == ["--model", "demo-output/model.pt", "--map", "demo-output/map.npz",
                            "--viewer", "8765", "--seconds", "60"], run_argv
    assert argvs[1][4:] == ["demo-output/dataset", "--out", "demo-output/model-160x90.pt",
                            "--input-size", "160x90"]
    # the evaluation's MCAP line is there exactly when the file is
    mcap = [quick_demo.out / "evaluation.mcap", quick_demo.out / "evaluation" / "evaluation.mcap"]
    assert ("evaluation.mcap" in quick_demo.text.split(NEXT, 1)[1]) == any(
        p.is_file() for p in mcap)
    env = {**os.environ, "PYTHONPATH": str(Path(youbotloc.__file__).parents[1])}
    outputs = []
    for argv in argvs:
        proc = subprocess.run([sys.executable, "-m", "youbotloc", *_as_tested(argv)[1:]],
                              cwd=quick_demo.cwd, env=env, capture_output=True, text=True,
                              timeout=180)
        assert proc.returncode == 0, (argv, proc.stderr[-3000:])
        outputs.append(proc.stdout + proc.stderr)
    # the run found the model and the map through the config, and says its compute time
    # (the simulated robot runs in virtual time: no "latency 0.0 ms")
    assert "map demo-output/map.npz" in outputs[0] and "compute" in outputs[0], outputs[0]
    assert "latency 0.0 ms" not in outputs[0]
    assert "live viewer on ws://127.0.0.1:" in outputs[0]
    meta = read_meta(quick_demo.out / "model-160x90.pt")
    assert meta.input_size == (160, 90)


@pytest.mark.slow
def test_config_yaml_is_the_set_up_the_demo_ran_with(quick_demo: QuickDemo) -> None:
    path = quick_demo.out / "config.yaml"
    cfg = load_config(path)  # the project's loader, as `youbotloc -c` reads it
    assert cfg == quick_demo.report.config
    # what the next commands need, against independent sources: the demo section's
    # defaults, the quick preset (the camera's scale and the live rate are not in it), the
    # files themselves
    d = DemoConfig()
    assert (cfg.train.input_width, cfg.train.input_height) == (d.input_width, d.input_height)
    assert read_meta(quick_demo.out / "model.pt").input_size == (d.input_width, d.input_height)
    assert cfg.camera.plugin == "sim"
    assert cfg.camera.params == {"fps": d.live_fps, "stereo": True, "scale": d.camera_scale}
    assert cfg.runtime.model == Path("demo-output/model.pt")
    loc = cfg.runtime.localizer
    assert loc.enabled and loc.map == Path("demo-output/map.npz")
    assert loc.map_sha256 == hashlib.sha256((quick_demo.out / "map.npz").read_bytes()).hexdigest()
    assert cfg.dataset_build.label_source == "ground_truth"
    assert cfg.dataset_build.split.pattern == d.split_pattern
    assert cfg.demo.record_s == 600.0  # the quick preset's
    assert not list(quick_demo.out.glob(".*.tmp"))


def test_write_config_round_trips_and_leaves_nothing_on_failure(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.demo import write_config

    cfg = default_config()
    write_config(cfg, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml") == cfg

    def broken(*a: object, **k: object) -> str:
        raise RuntimeError("disk gone")

    monkeypatch.setattr("youbotloc.demo.yaml.safe_dump", broken)
    with pytest.raises(RuntimeError):
        write_config(cfg, tmp_path / "other.yaml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.yaml"]


def test_the_demo_checks_its_extras_before_the_first_stage(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """Without matplotlib the plots are skipped (one warning, said first); without torch the
    demo refuses in one line before it records anything."""
    from youbotloc.demo import DemoSettings, run_demo

    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "torch", None)
    out = tmp_path / "demo"
    with caplog.at_level(logging.WARNING), pytest.raises(PluginError) as err:
        run_demo(out, DemoSettings.quick())
    assert str(err.value).startswith("the demo needs torch, which is not installed: ")
    assert [r.getMessage() for r in caplog.records] == [
        "the demo's plots (trajectory, loss curves, evaluation) skipped: matplotlib is not "
        "installed (pip install 'youbotloc[plot]')"]
    assert not out.exists()
