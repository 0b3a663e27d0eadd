"""The sections of record, train, evaluate, run and demo: YAML checks with file:line:key, the
commands' flags derived from them over the file, and where each value came from."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from tests.config import refused
from youbotloc.cli import build_parser, main
from youbotloc.cli.common import config_from_args
from youbotloc.cli.demo import demo_config_from_args
from youbotloc.cli.run import _apply
from youbotloc.cli.train import input_size_given, train_config
from youbotloc.config import Config, DemoConfig, EvaluateConfig
from youbotloc.config.demo import PRESETS
from youbotloc.config.flags import add_section_flags, apply_values, origins
from youbotloc.config.parse import replace_given
from youbotloc.config.runtime import FusionConfig
from youbotloc.errors import ConfigError


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


def _cfg(*argv: str) -> Config:
    return config_from_args(_args(*argv))


def _where(cfg: Config, section: tuple[str, ...]) -> dict[str, str]:
    return {k: o for k, _v, o in origins(cfg, section)}


@pytest.mark.parametrize("text, message", [
    ("recorder:\n  jpeg_quality: 0\n", r"r\.yaml:2: recorder\.jpeg_quality: must be >= 1"),
    ("recorder:\n  image_format: gif\n", r"r\.yaml:2: recorder\.image_format: expected one of"),
    ("train:\n  lr: 0.1\n", r"r\.yaml:2: train\.lr: unknown key"),
    ("train:\n  epochs: 0\n", r"r\.yaml:2: train\.epochs: must be >= 1"),
    ("evaluate:\n  batch: 0\n", r"r\.yaml:2: evaluate\.batch: must be >= 1"),
    ("evaluate:\n  split: test\n", r"r\.yaml:2: evaluate\.split: expected one of 'auto'"),
    ("evaluate:\n  device: ''\n", r"r\.yaml:2: evaluate\.device: must not be empty"),
    ("runtime:\n  fusion:\n    gate_chi2: -1\n",
     r"r\.yaml:3: runtime\.fusion\.gate_chi2: must be > 0"),
    ("runtime:\n  localizer:\n    enabled: true\n",
     r"r\.yaml:2: runtime\.localizer: enabled: true needs map"),
    ("demo:\n  epochs: 0\n", r"r\.yaml:2: demo\.epochs: must be >= 1"),
    ("demo:\n  split_pattern: train:5\n",
     r"r\.yaml:1: demo: split_pattern: split pattern 'train:5': needs train and test"),
    ("demo:\n  camera_scale: 2\n", r"r\.yaml:2: demo\.camera_scale: must be <= 1\.0"),
])
def test_yaml_errors_name_file_line_and_key(tmp_path: Path, text: str, message: str) -> None:
    assert re.search(message, refused(tmp_path, text))


def test_record_flags_override_the_recorder_section(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("recorder:\n  jpeg_quality: 70\n  image_format: png\n  base_rate_hz: 50\n")
    rc = _cfg("-c", str(f), "record").recorder
    assert (rc.jpeg_quality, rc.image_format, rc.base_rate_hz) == (70, "png", 50.0)
    cfg = _cfg("-c", str(f), "record", "--quality", "80", "--format", "jpeg",
               "--stream-gap-s", "2")
    rc = cfg.recorder
    assert (rc.jpeg_quality, rc.image_format, rc.stream_gap_s, rc.base_rate_hz) == (
        80, "jpeg", 2.0, 50.0)
    where = _where(cfg, ("recorder",))
    assert where["recorder.jpeg_quality"] == "--quality"
    assert where["recorder.base_rate_hz"] == f"{f}:4"
    assert where["recorder.queue_frames"] == "default"
    with pytest.raises(ConfigError, match="--quality: must be <= 100, got 101"):
        _cfg("record", "--quality", "101")


def test_train_flags_and_the_input_size(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("train:\n  epochs: 12\n  architecture: cnn_bn\n")
    cfg = train_config(_args("-c", str(f), "train", "ds", "--out", "m.pt", "--lr", "0.01",
                             "--no-cache", "--arch-params", '{"filters": 1e2}'))
    t = cfg.train
    assert (t.epochs, t.architecture, t.learning_rate, t.cache) == (12, "cnn_bn", 0.01, False)
    assert t.arch_params == {"filters": 100.0}  # JSON: 1e2 is a number
    assert not input_size_given(cfg)
    cfg = train_config(_args("train", "ds", "--out", "m.pt", "--input-size", "64x48"))
    assert (cfg.train.input_width, cfg.train.input_height) == (64, 48)
    assert _where(cfg, ("train",))["train.input_height"] == "--input-size"
    assert input_size_given(cfg)
    # a derived flag is more specific than --input-size
    cfg = train_config(_args("train", "ds", "--out", "m.pt", "--input-size", "64x48",
                             "--input-width", "80"))
    assert (cfg.train.input_width, cfg.train.input_height) == (80, 48)
    f.write_text("train:\n  input_height: 100\n")
    assert input_size_given(train_config(_args("-c", str(f), "train", "ds", "--out", "m")))
    with pytest.raises(ConfigError, match="--arch-params: expected a mapping"):
        train_config(_args("train", "ds", "--out", "m.pt", "--arch-params", "[1]"))


def test_evaluate_flags_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("evaluate:\n  batch: 16\n  plots: false\n")
    ev = _cfg("-c", str(f), "evaluate", "m.pt", "ds").evaluate
    assert ev == EvaluateConfig(batch=16, plots=False)
    cfg = _cfg("-c", str(f), "evaluate", "m.pt", "ds", "--batch", "8", "--plots",
               "--split", "random", "--device", "cuda:1")
    assert cfg.evaluate == EvaluateConfig(split="random", device="cuda:1", batch=8, plots=True)
    assert _where(cfg, ("evaluate",))["evaluate.plots"] == "--plots"
    assert _cfg("evaluate", "m.pt", "ds", "--no-plots").evaluate.plots is False


def test_run_flags_are_checked_when_parsed_and_override_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("runtime:\n  threads: 3\n  fusion:\n    odom_rate_hz: 20\n")
    cfg = _apply(_args("-c", str(f), "run", "--fusion-gate-chi2", "9", "--pose-guard", "off",
                       "--localizer-prior", "fused"))
    rc = cfg.runtime
    assert (rc.threads, rc.fusion.odom_rate_hz, rc.fusion.gate_chi2) == (3, 20.0, 9.0)
    assert rc.pose_guard.mode == "off" and rc.localizer.prior == "fused"
    where = _where(cfg, ("runtime",))
    assert where["runtime.fusion.gate_chi2"] == "--fusion-gate-chi2"
    assert where["runtime.fusion.odom_rate_hz"] == f"{f}:4"
    for bad in (["--threads", "999"], ["--fusion-gate-chi2", "nan"],
                ["--camera-offset", "left"]):
        with pytest.raises(SystemExit):
            _args("run", *bad)
        assert bad[0] in capsys.readouterr().err
    cfg = _apply(_args("run", "--map", "lab.npz"))
    assert _where(cfg, ("runtime", "localizer"))["runtime.localizer.map"] == "--map"


def test_a_flag_pinned_map_hash_stays_with_another_map(tmp_path: Path) -> None:
    pin = "b" * 64
    f = tmp_path / "r.yaml"
    f.write_text(f"runtime:\n  localizer: {{map: a.npz, map_sha256: {'a' * 64}}}\n")
    lc = _apply(_args("-c", str(f), "run", "--map", "b.npz", "--localizer-map-sha256", pin)
                ).runtime.localizer
    assert lc.map == Path("b.npz") and lc.map_sha256 == pin


def test_demo_presets_sit_between_the_file_and_the_flags(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("demo:\n  epochs: 7\n  live_s: 9\n  seed: 3\n")
    assert _cfg("-c", str(f), "demo").demo == DemoConfig(epochs=7, live_s=9.0, seed=3)
    cfg = demo_config_from_args(_args("-c", str(f), "demo", "--quick", "--epochs", "2",
                                      "--no-map"))
    d = cfg.demo
    assert d.epochs == 2                 # the flag over the preset
    assert d.live_s == 4.0               # the preset over the file
    assert d.seed == 3                   # the file where the preset says nothing
    assert d.localizer is False and d.record_s == DemoConfig.quick().record_s
    where = _where(cfg, ("demo",))
    assert (where["demo.live_s"], where["demo.epochs"], where["demo.seed"]) == (
        "--quick", "--epochs", f"{f}:4")
    acc = demo_config_from_args(_args("demo", "--preset", "accuracy")).demo
    assert acc == DemoConfig(**PRESETS["accuracy"]) == DemoConfig.accuracy()


def test_demo_presets_are_the_old_settings() -> None:
    q, full, acc = DemoConfig.quick(), DemoConfig.full(), DemoConfig.accuracy()
    assert (q.record_s, q.fps, q.epochs, q.live_s, q.base_rate_hz, q.camera_scale,
            q.map_max_keyframes) == (600.0, 0.5, 4, 4.0, 20.0, 0.5, 60)
    assert (full.record_s, full.fps, full.epochs, full.live_s, full.camera_scale,
            full.map_max_keyframes, full.input_width, full.input_height) == (
        1200.0, 1.25, 10, 15.0, 0.5, 300, 80, 45)
    assert (acc.record_s, acc.input_width, acc.input_height, acc.epochs, acc.live_s,
            acc.batch_size, acc.camera_scale, acc.map_max_keyframes) == (
        3600.0, 336, 188, 30, 30.0, 8, 1.0, 400)
    assert full == DemoConfig() and not full.augmenting
    assert replace_given(full, architecture="hybrid").augmenting
    assert not replace_given(full, architecture="hybrid", augment=False).augmenting


def test_demo_refuses_an_unknown_network_in_one_line(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    assert main(["demo", "--arch", "nope", "--out", "/nonexistent/x"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--arch 'nope': unknown network" in err


def test_config_show_lists_every_stage(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "--json"]) == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    for key in ("recorder.jpeg_quality", "dataset_build.tolerance_s",
                "dataset_import.split.pattern", "train.learning_rate", "map.n_features",
                "localizer.ratio", "evaluate.batch", "runtime.fusion.gate_chi2",
                "demo.record_s"):
        assert doc[key]["origin"] == "default", key


def test_apply_values_checks_and_records_the_origin() -> None:
    from youbotloc.config import default_config
    cfg = apply_values(default_config(), [(("evaluate", "batch"), "32", "--x"),
                                          (("train", "epochs"), 5, "--y")])
    assert cfg.evaluate.batch == 32 and cfg.train.epochs == 5
    assert dict(cfg.flag_origins) == {("evaluate", "batch"): "--x", ("train", "epochs"): "--y"}
    with pytest.raises(ConfigError, match="--x: must be >= 1, got 0"):
        apply_values(default_config(), [(("evaluate", "batch"), 0, "--x")])


def test_a_renamed_flag_with_dashes_is_taken_as_it_is() -> None:
    p = argparse.ArgumentParser()
    add_section_flags(p, FusionConfig, ("runtime", "fusion"), prefix="fusion-",
                      renamed={"enabled": "--fusion"}, only=("enabled", "gate_chi2"))
    text = p.format_help()
    assert "--fusion, --no-fusion" in text and "--fusion-gate-chi2" in text
    assert "--fusion-enabled" not in text
