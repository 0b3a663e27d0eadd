"""Flags derived from config dataclasses, --set, and ``youbotloc config show``."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import pytest

from youbotloc.cli import main
from youbotloc.config import LocalizerConfig, MapConfig, default_config, load_config
from youbotloc.config.flags import add_section_flags, add_set_flag, apply_flags, origins
from youbotloc.errors import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_set_flag(p)
    add_section_flags(p, MapConfig, ("map",),
                      deprecated={"keyframe-dist": "keyframe_dist_m"})
    add_section_flags(p, LocalizerConfig, ("localizer",), prefix="loc-")
    return p


def test_a_flag_overrides_the_file_which_overrides_the_default(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("map:\n  n_features: 1500\n  keyframe_dist_m: 0.3\n")
    args = _parser().parse_args(["--n-features", "2000", "--loc-min-inliers", "25",
                                 "--grid", "4,3", "--no-loc-mutual"])
    cfg = apply_flags(load_config(f), args)
    assert cfg.map.n_features == 2000          # flag over file
    assert cfg.map.keyframe_dist_m == 0.3       # file over default
    assert cfg.map.max_keyframes == 3000        # default (MapConfig's own)
    assert cfg.map.grid == (4, 3)
    assert cfg.localizer.min_inliers == 25 and cfg.localizer.mutual is False
    where = {k: o for k, _v, o in origins(cfg, ("map",))}
    assert where["map.n_features"] == "--n-features"
    assert where["map.keyframe_dist_m"] == f"{f}:3"
    assert where["map.max_keyframes"] == "default"


@pytest.mark.parametrize("argv, message", [
    (["--n-features", "10"], "--n-features: must be >= 50, got 10"),
    (["--keyframe-dist-m", "nan"], "--keyframe-dist-m: expected a finite number"),
    (["--keyframe-dist-m", "inf"], "--keyframe-dist-m: expected a finite number"),
    (["--loc-ratio", "1.5"], "--loc-ratio: must be <= 1.0"),
    (["--loc-min-inliers", "ten"], "--loc-min-inliers: expected an integer"),
    (["--max-depth-m", "0.1"], "max_depth_m must be above min_depth_m"),
    (["--set", "map.nope=3"], "no such setting 'map.nope'"),
    (["--set", "map"], "expected KEY=VALUE"),
    (["--set", "map.calibration=3"], "is a section"),
])
def test_bad_values_name_the_flag(argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        apply_flags(default_config(), _parser().parse_args(argv))


def test_set_reaches_any_key_and_optional_gates_take_none() -> None:
    args = _parser().parse_args(["--set", "map.calibration.margin=0.8",
                                 "--set", "localizer.min_inliers=40",
                                 "--loc-min-inliers", "none"])
    cfg = apply_flags(default_config(), args)
    assert cfg.map.calibration.margin == 0.8
    assert cfg.localizer.min_inliers is None  # the derived flag comes after --set


def test_an_old_flag_spelling_works_and_warns(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        cfg = apply_flags(default_config(), _parser().parse_args(["--keyframe-dist", "0.4"]))
    assert cfg.map.keyframe_dist_m == 0.4
    assert "--keyframe-dist is deprecated: use --keyframe-dist-m" in caplog.text
    both = _parser().parse_args(["--keyframe-dist", "0.4", "--keyframe-dist-m", "0.2"])
    assert apply_flags(default_config(), both).map.keyframe_dist_m == 0.2  # the new one wins


def test_help_comes_from_the_docstring_and_shows_the_default() -> None:
    text = _parser().format_help()
    assert "--keyframe-angle-deg" in text and "(default 8.0; map.keyframe_angle_deg)" in text
    assert "Lowe's ratio test" in text


def test_config_show_prints_value_and_origin(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("localizer:\n  min_inliers: 25\n")
    rc = main(["-c", str(f), "--set", "map.n_features=1200", "config", "show", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["localizer.min_inliers"] == {"value": 25, "origin": f"{f}:2"}
    assert doc["map.n_features"] == {"value": 1200, "origin": "--set map.n_features"}
    assert doc["localizer.ratio"] == {"value": 0.8, "origin": "default"}
    assert doc["runtime.fusion.gate_chi2"]["origin"] == "default"
    rc = main(["config", "show", "map.calibration"])
    out = capsys.readouterr().out
    assert rc == 0 and "map.calibration.margin" in out and "localizer" not in out


def test_config_show_errors_are_one_line(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no section 'nope'" in err
    f = tmp_path / "bad.yaml"
    f.write_text("map:\n  n_features: 3\n")
    assert main(["-c", str(f), "config", "show"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{f}:2: map.n_features: must be >= 50" in err


def test_yaml_localizer_and_map_sections_refuse_unknown_keys(tmp_path: Path) -> None:
    f = tmp_path / "r.yaml"
    f.write_text("localizer:\n  min_inlier: 25\n")
    with pytest.raises(ConfigError, match=r"r\.yaml:2: localizer\.min_inlier: unknown key"):
        load_config(f)
    f.write_text("map:\n  calibration:\n    margin: -1\n")
    with pytest.raises(ConfigError, match=r"r\.yaml:3: map\.calibration\.margin: must be >= 0"):
        load_config(f)
    f.write_text("flag_origins: []\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(f)
