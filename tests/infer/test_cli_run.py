"""``youbotloc run`` argument handling: overrides of the runtime section and of the sinks."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.infer.conftest import make_model_file
from youbotloc.cli import build_parser, main
from youbotloc.cli.run import _apply
from youbotloc.config import Config, PluginSpec
from youbotloc.errors import UsageError


def cfg_for(*argv: str) -> Config:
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
    assert cfg.sinks == [PluginSpec("jsonl", {"path": "out.jsonl", "append": False}),
                         PluginSpec("udp", {"host": "10.0.0.5", "port": 5600}),
                         PluginSpec("udp", {"host": "::1", "port": 7}),
                         PluginSpec("ros2", {})]
    assert cfg_for("--no-sinks").sinks == []
    assert cfg_for("--jsonl", "o.jsonl", "--append").sinks == [
        PluginSpec("jsonl", {"path": "o.jsonl", "append": True})]


def test_jsonl_refuses_an_existing_file_unless_appending(tmp_path: Path) -> None:
    from youbotloc.config import parse_mapping
    from youbotloc.errors import DeviceIOError
    from youbotloc.infer.sinks import JsonLinesSink
    p = tmp_path / "poses.jsonl"
    p.write_text('{"old": 1}\n')
    with pytest.raises(DeviceIOError, match="exists"):
        JsonLinesSink(parse_mapping(JsonLinesSink.Config, {"path": str(p), "append": False})
                      ).open()
    s = JsonLinesSink(parse_mapping(JsonLinesSink.Config, {"path": str(p), "append": True}))
    s.open()
    s.close()
    assert p.read_text() == '{"old": 1}\n'  # kept, to be added to


def test_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--udp", "nohost"])
    assert "expected HOST:PORT" in capsys.readouterr().err
    for bad in (["--seconds", "0"], ["--seconds", "nan"], ["--threads", "-1"],
                ["--udp", "host:70000"]):
        with pytest.raises(SystemExit):
            cfg_for(*bad)
        assert "--" in capsys.readouterr().err
    with pytest.raises(UsageError, match="cannot be combined"):
        cfg_for("--no-sinks", "--ros2")


def test_map_turns_the_localizer_on(tmp_path: Path) -> None:
    assert not cfg_for().runtime.localizer.enabled
    lc = cfg_for("--map", "lab.npz").runtime.localizer
    assert lc.enabled and lc.map == Path("lab.npz") and lc.map_sha256 is None
    pinned = "a" * 64
    cfg_file = tmp_path / "robot.yaml"
    cfg_file.write_text(f"runtime:\n  localizer: {{map: lab.npz, map_sha256: {pinned}}}\n")

    def with_file(*argv: str) -> Config:
        return _apply(build_parser().parse_args(["-c", str(cfg_file), "run", *argv]))
    lc = with_file("--localizer").runtime.localizer
    assert lc.enabled and lc.map_sha256 == pinned
    # another map than the pinned one drops the pin (it is of the other file)
    assert with_file("--map", "b.npz").runtime.localizer.map_sha256 is None
    assert with_file("--map", "lab.npz").runtime.localizer.map_sha256 == pinned
    assert not with_file("--no-localizer").runtime.localizer.enabled


def test_localizer_flags_that_cannot_work() -> None:
    with pytest.raises(UsageError, match="needs a map"):
        cfg_for("--localizer")
    with pytest.raises(UsageError, match="cannot be combined"):
        cfg_for("--map", "m.npz", "--no-localizer")


def test_a_missing_map_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    from tests.infer.conftest import make_model_file
    from youbotloc.cli import main
    model = make_model_file(tmp_path / "m.pt", width=672, height=376)
    rc = main(["run", "--model", str(model), "--map", str(tmp_path / "nope.npz"),
               "--seconds", "0.1", "--no-sinks", "--pose-guard", "off"])
    err = capsys.readouterr().err
    assert rc == 2 and "nope.npz" in err and "Traceback" not in err


def test_events_file_gets_the_runs_start_and_stop_and_is_appended_to(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = make_model_file(tmp_path / "m.pt", width=672, height=376)
    events = tmp_path / "logs" / "events.jsonl"
    argv = ["run", "--model", str(model), "--seconds", "0.5", "--no-sinks", "--pose-guard",
            "off", "--events", str(events)]
    assert main(argv) == 0
    assert main(argv) == 0  # a second run (a service restart) adds to the same file
    ev = [json.loads(line) for line in events.read_text().splitlines()]
    assert [e["kind"] for e in ev] == ["start", "stop", "start", "stop"]
    assert ev[1]["reason"] == "time" and ev[1]["poses"] > 0
    assert all(set(e) >= {"t_ns", "clock", "kind", "message"} for e in ev)


def test_events_into_a_fifo_or_a_read_only_place_is_refused_before_the_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = make_model_file(tmp_path / "m.pt", width=672, height=376)
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "file").write_text("")
    for bad in (tmp_path / "fifo", tmp_path / "file" / "events.jsonl"):
        rc = main(["run", "--model", str(model), "--seconds", "0.5", "--no-sinks",
                   "--pose-guard", "off", "--events", str(bad)])
        err = capsys.readouterr().err
        assert rc == 2 and str(bad) in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1
