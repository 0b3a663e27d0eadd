"""Config parsing: every bad file gets a message naming file, line, key path and problem."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from youbotloc.config import (
    Config,
    KeyPath,
    PluginSpec,
    default_config,
    load_config,
    loads_config,
)
from youbotloc.errors import ConfigError

GOOD = textwrap.dedent("""\
    name: lab-youbot
    base:
      plugin: sim
    sim:
      seed: 7
      remote_clock_offset_s: -0.2
    arm_poses:
      viewing: [2.9, 0.6, -1.8, 3.0, 2.9]
    recorder:
      jpeg_quality: 80
    runtime:
      fusion:
        enabled: false
    """)

# (yaml text, expected substring(s) of the message)
BAD = [
    ("sim:\n  seed: seven\n", ["robot.yaml:2", "sim.seed", "expected an integer", "'seven'"]),
    ("simm:\n  seed: 1\n", ["robot.yaml:1", "simm", "unknown key", "known keys"]),
    ("sim:\n  speed_m_s: -1\n", ["robot.yaml:2", "sim.speed_m_s", "must be > 0"]),
    ("recorder:\n  jpeg_quality: 101\n", ["robot.yaml:2", "recorder.jpeg_quality", "<= 100"]),
    ("recorder:\n  image_format: gif\n", ["recorder.image_format", "one of 'jpeg', 'png'"]),
    ("arm_poses:\n  viewing: [1, 2, 3]\n", ["robot.yaml:2", "arm_poses.viewing",
                                             "a list of 5 values"]),
    ("arm_poses:\n  viewing: [1, 2, 3, x, 5]\n", ["arm_poses.viewing[3]", "expected a number"]),
    ("arm_poses:\n  candle: [1, 2, 3, 4, 5]\n", ["arm_poses", "'viewing' pose is required"]),
    ("base: sim\n", ["robot.yaml:1", "base", "expected a mapping"]),
    ("base:\n  params: {}\n", ["base", "missing required key 'plugin'"]),
    ("runtime:\n  fusion:\n    enabled: yes please\n", ["robot.yaml:3", "runtime.fusion.enabled",
                                                          "true or false"]),
    ("sim: [1, 2\n", ["robot.yaml", "not valid YAML"]),
    ("sim:\n  seed: 1\n  seed: 2\n", ["robot.yaml:3", "duplicate key", "sim.seed"]),
    ("- just\n- a list\n", ["robot.yaml", "expected a mapping"]),
    ("sim:\n  realtime: 1\n", ["sim.realtime", "true or false"]),
    ("source: x\n", ["source", "unknown key"]),
    ("camera_mount:\n  xyz: [0, 0, .inf]\n", ["camera_mount.xyz[2]", "finite"]),
]


def test_good_file_parses(tmp_path: Path) -> None:
    p = tmp_path / "robot.yaml"
    p.write_text(GOOD)
    cfg = load_config(p)
    assert cfg.name == "lab-youbot"
    assert cfg.sim.seed == 7 and cfg.sim.remote_clock_offset_s == -0.2
    assert cfg.arm_poses["viewing"] == (2.9, 0.6, -1.8, 3.0, 2.9)
    assert cfg.recorder.jpeg_quality == 80
    assert cfg.runtime.fusion.enabled is False
    assert cfg.runtime.fusion.gate_chi2 == 16.0  # untouched defaults survive
    assert cfg.path == p


@pytest.mark.parametrize(("text", "expected"), BAD, ids=[b[0][:24] for b in BAD])
def test_bad_files_name_file_line_key_and_problem(tmp_path: Path, text: str,
                                                  expected: list[str]) -> None:
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    msg = str(info.value)
    assert "\n" not in msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load_config("/nonexistent/robot.yaml")


def test_empty_file_is_the_default(tmp_path: Path) -> None:
    p = tmp_path / "empty.yaml"
    p.write_text("# nothing\n")
    assert load_config(p) == default_config()


def test_config_is_frozen() -> None:
    cfg = default_config()
    field = "name"  # by name: mypy already refuses ``cfg.name = ...``; this checks run time
    with pytest.raises(AttributeError):
        setattr(cfg, field, "x")


def test_to_dict_round_trips() -> None:
    import yaml

    cfg = loads_config(GOOD, "a.yaml")
    again = loads_config(yaml.safe_dump(cfg.to_dict()), "b.yaml")
    assert again == cfg


def test_examples_parse() -> None:
    root = Path(__file__).resolve().parents[2] / "examples"
    files = sorted(root.glob("*.yaml"))
    assert files, "examples/ has no configs"
    for f in files:
        assert isinstance(load_config(f), Config)


def test_example_plugin_params_match_the_plugins() -> None:
    """Every device section of every shipped config passes its plugin's own schema."""
    from youbotloc import registry

    root = Path(__file__).resolve().parents[2]
    for f in sorted((root / "examples").glob("*.yaml")) + [root / "deploy" / "robot.yaml"]:
        cfg = load_config(f)
        specs: list[tuple[str, PluginSpec, KeyPath]] = [
            ("base", cfg.base, ("base",)), ("arm", cfg.arm, ("arm",)),
            ("camera", cfg.camera, ("camera",))]
        specs += [("sink", s, ("sinks", i)) for i, s in enumerate(cfg.sinks)]
        for kind, spec, path in specs:
            cls = registry.load(kind, spec.plugin)
            registry.plugin_config(cls, spec.params, cfg.source, path + ("params",))
