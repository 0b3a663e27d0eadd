"""``youbotloc run`` argument handling: overrides of the runtime section and of the sinks."""

from __future__ import annotations

from pathlib import Path

import pytest

from youbotloc.cli import build_parser
from youbotloc.cli.run import _apply
from youbotloc.config import PluginSpec
from youbotloc.errors import UsageError


def cfg_for(*argv: str):  # type: ignore[no-untyped-def]
    return _apply(build_parser().parse_args(["run", *argv]))


def test_defaults_come_from_the_config() -> None:
    cfg = cfg_for()
    assert cfg.runtime.backend == "auto" and cfg.runtime.fusion.enabled
    assert cfg.sinks == [PluginSpec("jsonl", {"path": "-"})]


def test_overrides() -> None:
    cfg = cfg_for("--model", "m.onnx", "--backend", "onnxruntime", "--device", "cpu",
                  "--no-fp16", "--no-fusion", "--pose-guard", "warn", "--threads", "2")
    rc = cfg.runtime
    assert rc.model == Path("m.onnx") and rc.backend == "onnxruntime" and rc.device == "cpu"
    assert not rc.fp16 and not rc.fusion.enabled and rc.pose_guard.mode == "warn"
    assert rc.threads == 2


def test_sink_options_replace_the_configured_sinks() -> None:
    cfg = cfg_for("--jsonl", "out.jsonl", "--udp", "10.0.0.5:5600", "--udp", "[::1]:7",
                  "--ros2")
    assert cfg.sinks == [PluginSpec("jsonl", {"path": "out.jsonl"}),
                         PluginSpec("udp", {"host": "10.0.0.5", "port": 5600}),
                         PluginSpec("udp", {"host": "::1", "port": 7}),
                         PluginSpec("ros2", {})]
    assert cfg_for("--no-sinks").sinks == []


def test_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--udp", "nohost"])
    assert "expected HOST:PORT" in capsys.readouterr().err
    with pytest.raises(UsageError, match="--seconds must be positive"):
        cfg_for("--seconds", "0")
    with pytest.raises(UsageError, match="cannot be combined"):
        cfg_for("--no-sinks", "--ros2")
