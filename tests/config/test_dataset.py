"""The dataset_build and dataset_import sections: YAML checks with file:line:key, flags over
the file, old flag spellings, and the keyword arguments older callers pass."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from tests.config import refused
from youbotloc.cli import build_parser, main
from youbotloc.cli.common import config_from_args
from youbotloc.config import Config, DatasetBuildConfig, ImportConfig
from youbotloc.config.dataset import SplitConfig, parse_block_pattern
from youbotloc.config.flags import origins
from youbotloc.dataset.build import build_settings
from youbotloc.dataset.importer import import_settings
from youbotloc.errors import ConfigError, DatasetError


def _cfg(*argv: str) -> Config:
    return config_from_args(build_parser().parse_args(list(argv)))


def _build(*flags: str, file: Path | None = None) -> Config:
    pre = ["-c", str(file)] if file else []
    return _cfg(*pre, "dataset", "build", "s1", "--out", "d", *flags)


def _import(*flags: str, file: Path | None = None) -> Config:
    pre = ["-c", str(file)] if file else []
    return _cfg(*pre, "dataset", "import", "frames", "--out", "d", *flags)


@pytest.mark.parametrize("text, message", [
    ("dataset_build:\n  tolerance_s: -1\n", r"r\.yaml:2: dataset_build\.tolerance_s: must be > 0"),
    ("dataset_build:\n  image_size: 336\n", r"r\.yaml:2: dataset_build\.image_size: expected a "
     "string, got 336"),
    ("dataset_build:\n  image_size: 336y188\n",
     r"r\.yaml:1: dataset_build: image_size: '336y188': expected WIDTHxHEIGHT"),
    ("dataset_build:\n  image_size: 4x4\n",
     r"r\.yaml:1: dataset_build: image_size: '4x4': each side must be 8"),
    ("dataset_build:\n  labels: odometry\n",
     r"r\.yaml:2: dataset_build\.labels: unknown key \(known keys: base_frame,"),
    ("dataset_build:\n  external:\n    clock: gps\n",
     r"r\.yaml:3: dataset_build\.external\.clock: expected one of 'host_mono'"),
    ("dataset_build:\n  split:\n    pattern: train:5,test\n",
     r"r\.yaml:2: dataset_build\.split: pattern: split pattern 'train:5,test'"),
    ("dataset_import:\n  split:\n    select_fraction: 0.5\n    test_fraction: 0.5\n",
     r"r\.yaml:2: dataset_import\.split: select \+ test fractions must leave frames"),
    ("dataset_import:\n  fps: 0.001\n", r"r\.yaml:2: dataset_import\.fps: must be >= 0\.01"),
    ("dataset_import:\n  max_dt_s: .nan\n",
     r"r\.yaml:2: dataset_import\.max_dt_s: expected a finite number"),
    ("dataset_import:\n  poses_format: json\n",
     r"r\.yaml:2: dataset_import\.poses_format: expected one of 'auto'"),
])
def test_yaml_errors_name_file_line_and_key(tmp_path: Path, text: str, message: str) -> None:
    assert re.search(message, refused(tmp_path, text))


def test_build_flags_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("dataset_build:\n  tolerance_s: 0.3\n  label_source: odometry\n"
                 "  split:\n    seed: 7\n    pattern: train:10,skip:1,test:5\n"
                 "  external:\n    clock: host_realtime\n")
    b = _build(file=f).dataset_build
    assert (b.tolerance_s, b.label_source, b.split.seed, b.external.clock) == (
        0.3, "odometry", 7, "host_realtime")
    assert b.split.pattern == "train:10,skip:1,test:5" and b.plot and not b.base_frame
    cfg = _build("--tolerance-s", "0.2", "--labels", "ground_truth", "--seed", "3",
                 "--split-offset", "4", "--base-frame", "--no-plot", "--image-size", "336x188",
                 "--labels-clock", "host_mono", "--labels-offset-s", "-1.5", file=f)
    b = cfg.dataset_build
    assert (b.tolerance_s, b.label_source, b.split.seed, b.split.offset) == (
        0.2, "ground_truth", 3, 4.0)
    assert b.split.pattern == "train:10,skip:1,test:5"  # from the file, under the flags
    assert b.base_frame and not b.plot and b.size == (336, 188)
    assert (b.external.clock, b.external.time_offset_s) == ("host_mono", -1.5)
    where = {k: o for k, _v, o in origins(cfg, ("dataset_build",))}
    assert where["dataset_build.tolerance_s"] == "--tolerance-s"
    assert where["dataset_build.split.pattern"] == f"{f}:6"
    assert where["dataset_build.split.offset"] == "--split-offset"
    assert where["dataset_build.workers"] == "default"


def test_import_flags_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("dataset_import:\n  max_dt_s: 0.05\n  fps: 30\n  labels_frame: base\n")
    i = _import(file=f).dataset_import
    assert (i.max_dt_s, i.fps, i.labels_frame) == (0.05, 30.0, "base")
    i = _import("--max-dt-s", "0.1", "--fps", "none", "--depth-scale-m", "0.001",
                "--poses-format", "tum", "--test-fraction", "0.2", file=f).dataset_import
    assert (i.max_dt_s, i.fps, i.depth_scale_m, i.poses_format) == (0.1, None, 0.001, "tum")
    assert i.split.test_fraction == 0.2 and i.labels_frame == "base"


@pytest.mark.parametrize("argv, message", [
    (["--tolerance-s", "inf"], "--tolerance-s: expected a finite number"),
    (["--tolerance-s", "0"], "--tolerance-s: must be > 0.0"),
    (["--seed", "-1"], "--seed: must be >= 0"),
    (["--image-size", "9999999x2"], "--image-size: image_size: '9999999x2': each side"),
    (["--split-pattern", "train:1,test:2s"], "--split-pattern: pattern: split pattern .* mixes"),
    (["--select-fraction", "0.6", "--test-fraction", "0.5"], "must leave frames to train on"),
])
def test_bad_build_flags_name_the_flag(argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _build(*argv)


@pytest.mark.parametrize("old, new, path, value", [
    ("--tolerance", "--tolerance-s", ("dataset_build", "tolerance_s"), 0.4),
    ("--labels-offset", "--labels-offset-s", ("dataset_build", "external", "time_offset_s"),
     2.0),
    ("--max-dt", "--max-dt-s", ("dataset_import", "max_dt_s"), 0.05),
    ("--depth-scale", "--depth-scale-m", ("dataset_import", "depth_scale_m"), 0.001),
])
def test_old_flag_spellings_work_and_warn(old: str, new: str, path: tuple[str, ...],
                                          value: float, caplog: pytest.LogCaptureFixture
                                          ) -> None:
    parse = _build if path[0] == "dataset_build" else _import
    with caplog.at_level(logging.WARNING):
        cfg = parse(old, str(value))
    obj: object = cfg
    for p in path:
        obj = getattr(obj, p)
    assert obj == value
    assert f"{old} is deprecated: use {new}" in caplog.text
    assert caplog.text.count("deprecated") == 1
    assert dict(cfg.flag_origins)[path] == old


def test_an_old_spelling_that_is_out_of_range_is_named(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    rc = main(["dataset", "import", str(tmp_path), "--poses", "p.csv", "--fps", "5",
               "--max-dt", "1e300", "--out", str(tmp_path / "d")])
    err = capsys.readouterr().err
    assert rc == 2 and "--max-dt: must be <= 3600.0" in err and not (tmp_path / "d").exists()


def test_config_show_lists_the_dataset_sections(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("dataset_import:\n  split:\n    seed: 5\n")
    assert main(["-c", str(f), "--set", "dataset_build.split.seed=9", "config", "show",
                 "dataset_build.split"]) == 0
    out = capsys.readouterr().out
    assert "dataset_build.split.seed" in out and "# --set dataset_build.split.seed" in out
    assert "dataset_import" not in out
    assert main(["-c", str(f), "config", "show", "dataset_import"]) == 0
    out = capsys.readouterr().out
    rows = {ln.split(" = ")[0].strip(): ln.split(" = ")[1] for ln in out.splitlines()}
    assert rows["dataset_import.split.seed"] == f"5  # {f}:3"
    assert rows["dataset_import.max_dt_s"] == "0.02  # default"


def test_split_config_is_the_split_grammar() -> None:
    s = SplitConfig(pattern="train:160,skip:10,test:30", offset=5.0)
    assert s.block_pattern() == parse_block_pattern("train:160,skip:10,test:30", offset=5.0)
    assert s.random_params() == {"select_fraction": 0.1, "test_fraction": 0.1, "seed": 0}
    for bad in ({"pattern": "train:1"}, {"select_fraction": 0.9, "test_fraction": 0.1},
                {"offset": -1.0}, {"seed": 2**32}):
        with pytest.raises(ValueError):
            SplitConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(DatasetError):  # the grammar itself, as dataset.format names it
        parse_block_pattern("train:1,nap:2")


def test_keyword_arguments_of_older_callers_are_set_over_the_config() -> None:
    pat = parse_block_pattern("train:10,skip:1,test:5", offset=2.0)
    base = DatasetBuildConfig(tolerance_s=0.5, workers=1)
    cfg = build_settings(base, to_camera=False, image_size=(32, 24), split_pattern=pat,
                         seed=4, label_source="odometry")
    assert cfg.base_frame and cfg.size == (32, 24) and cfg.label_source == "odometry"
    assert (cfg.split.pattern, cfg.split.offset, cfg.split.seed) == (
        "train:10,skip:1,test:5", 2.0, 4)
    assert (cfg.tolerance_s, cfg.workers) == (0.5, 1)  # the config's, where no argument
    assert build_settings(None) == DatasetBuildConfig()
    with pytest.raises(ConfigError, match="DatasetBuildConfig: tolerance_s: must be > 0"):
        build_settings(None, tolerance_s=0.0)
    imp = import_settings(ImportConfig(fps=10.0), max_dt_s=0.1, split_pattern="train:3,test:1")
    assert (imp.fps, imp.max_dt_s, imp.split.pattern) == (10.0, 0.1, "train:3,test:1")
    with pytest.raises(ConfigError, match="ImportConfig: max_dt_s: must be <= 3600"):
        import_settings(None, max_dt_s=1e300)
