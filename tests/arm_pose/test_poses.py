"""Saving poses into the set-up file keeps its comments and layout; refusals lose nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from youbotloc.arm_pose.poses import distances, get_pose, guess_indent, save_pose
from youbotloc.config import load_config
from youbotloc.errors import ConfigError, UsageError

ROBOT = """\
# Lab youBot, camera on the gripper
name: lab-bot   # shown in the status line

arm:
    plugin: sim       # the simulated arm
arm_poses:
    # tuned by hand on 2026-11-02
    viewing: [2.9496, 0.65, -1.85, 3.25, 2.9234]   # the model's viewpoint
    candle:
    - 2.9496
    - 1.1345     # straight up
    - -2.5482
    - 1.789
    - 2.9234
    rest: [0.11, 0.11, -0.12, 0.12, 0.21]
arm_safety:
    margin_rad: 0.05   # keep away from the stops
"""


@pytest.fixture
def robot(tmp_path: Path) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(ROBOT)
    return p


def test_save_new_pose_keeps_every_comment_and_line(robot: Path) -> None:
    q = (1.0, 1.1, -1.2, 1.3, 1.4)
    assert save_pose(robot, "shelf", q) is None
    text = robot.read_text()
    old_lines = ROBOT.splitlines()
    new_lines = text.splitlines()
    # every original line is still there, in order; only the new pose was added
    assert [ln for ln in new_lines if "shelf" not in ln] == old_lines
    assert "    shelf: [1.0, 1.1, -1.2, 1.3, 1.4]" in new_lines
    assert load_config(robot).arm_poses["shelf"] == q


def test_replace_pose_in_place_needs_overwrite(robot: Path) -> None:
    with pytest.raises(UsageError, match="already exists.*--force"):
        save_pose(robot, "viewing", (2.9, 0.6, -1.8, 3.2, 2.9))
    assert robot.read_text() == ROBOT
    prev = save_pose(robot, "viewing", (2.9, 0.6, -1.8, 3.2, 2.9), overwrite=True)
    assert prev == (2.9496, 0.65, -1.85, 3.25, 2.9234)
    text = robot.read_text()
    assert "viewing: [2.9, 0.6, -1.8, 3.2, 2.9]" in text
    assert "# the model's viewpoint" in text and "# tuned by hand on 2026-11-02" in text
    assert text.count("\n") == ROBOT.count("\n")


def test_replace_block_style_pose_keeps_its_style_and_comment(robot: Path) -> None:
    save_pose(robot, "candle", (2.9, 1.1, -2.5, 1.7, 2.9), overwrite=True)
    text = robot.read_text()
    assert "    - 1.1" in text and "# straight up" in text
    assert load_config(robot).arm_poses["candle"] == (2.9, 1.1, -2.5, 1.7, 2.9)
    assert text.count("\n") == ROBOT.count("\n")


def test_file_without_pose_section_gets_defaults_plus_the_new_pose(tmp_path: Path) -> None:
    p = tmp_path / "r.yaml"
    p.write_text("# minimal\nname: x\n")
    save_pose(p, "mine", (1, 1, -1, 1, 1))
    cfg = load_config(p)
    assert set(cfg.arm_poses) == {"viewing", "candle", "rest", "mine"}
    assert p.read_text().startswith("# minimal\nname: x\n")


def test_invalid_file_is_refused_and_untouched(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("arm_safety: {margin_rad: -1}\n")
    with pytest.raises(ConfigError, match="margin_rad"):
        save_pose(p, "x", (1, 1, -1, 1, 1))
    assert p.read_text() == "arm_safety: {margin_rad: -1}\n"
    with pytest.raises(ConfigError, match="not found"):
        save_pose(tmp_path / "missing.yaml", "x", (1, 1, -1, 1, 1))


def test_bad_names_and_values(robot: Path) -> None:
    for name in ("", "1abc", "a b", "x" * 80, "a:b"):
        with pytest.raises(UsageError):
            save_pose(robot, name, (1, 1, -1, 1, 1))
    with pytest.raises(UsageError):
        save_pose(robot, "ok", (1, 1, -1, 1))
    with pytest.raises(UsageError):
        save_pose(robot, "ok", (1, 1, -1, 1, float("nan")))
    assert robot.read_text() == ROBOT


def test_no_temporary_files_left_behind(robot: Path) -> None:
    save_pose(robot, "a", (1, 1, -1, 1, 1))
    assert sorted(x.name for x in robot.parent.iterdir()) == ["robot.yaml"]


def test_guess_indent() -> None:
    assert guess_indent(ROBOT) == (4, 0)
    assert guess_indent("a:\n  b:\n    - 1\n") == (2, 2)
    assert guess_indent("a: 1\n") == (2, 0)


def test_get_pose_and_distances() -> None:
    poses = {"a": (0.0,) * 5, "b": (1.0, 0, 0, 0, 0)}
    with pytest.raises(UsageError, match="known: a, b"):
        get_pose(poses, "c")
    d = distances((0.9, 0, 0, 0, 0), poses)
    assert [x.name for x in d] == ["b", "a"]
    assert d[0].max_abs_rad == pytest.approx(0.1) and d[1].worst_joint == 0
