"""The ``sim:`` section: defaults, range checks and the path-fits-the-room rule."""

from __future__ import annotations

import pytest

from youbotloc.config import loads_config
from youbotloc.errors import ConfigError


def test_defaults_are_the_thesis_lab() -> None:
    sim = loads_config("{}\n").sim
    assert (sim.path_length_m, sim.path_width_m) == (11.0, 1.5)
    assert sim.route == "shuttle" and not sim.realtime
    assert sim.remote_clock_offset_s == 0.35


@pytest.mark.parametrize(("text", "message"), [
    ("sim: {route: zigzag}\n", "robot.yaml:1: sim.route"),
    ("sim:\n  seed: 1\n  wheel_slip: -0.1\n", "robot.yaml:3: sim.wheel_slip"),
    ("sim:\n  frame_drop_prob: 1.5\n", "sim.frame_drop_prob"),
    ("sim:\n  speed_m_s: 0\n", "sim.speed_m_s"),
    ("sim:\n  colour: red\n", "unknown key"),
    ("sim: {path_length_m: 12.5}\n", "must be at least 1 m shorter than room_length_m"),
    ("sim:\n  room_width_m: 2.0\n", "must be at least 0.8 m narrower than room_width_m"),
])
def test_bad_sim_sections_name_file_line_and_key(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        loads_config(text, "robot.yaml")


def test_a_small_room_is_fine() -> None:
    sim = loads_config("sim: {room_length_m: 4, room_width_m: 2, path_length_m: 3, "
                       "path_width_m: 0.5}\n").sim
    assert sim.room_length_m == 4.0
