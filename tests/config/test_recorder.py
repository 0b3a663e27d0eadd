"""The ``recorder:`` section: the encode queue sized by the camera's negotiated rate."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from youbotloc.config import parse_mapping
from youbotloc.config.recorder import UNKNOWN_RATE_FRAMES, RecorderConfig
from youbotloc.errors import ConfigError


@pytest.mark.parametrize(("queue_s", "fps", "frames"), [
    (1.0, 60, 60),      # HD720 stereo at 60 fps: one second
    (1.0, 100, 100),    # VGA at 100 fps
    (1.0, 15, 15),      # HD2K at 15 fps: 15 frames, not a VGA-sized count of 16 MB frames
    (0.5, 59.94, 30),   # rounded up
    (0.01, 15, 2),      # never fewer than 2
])
def test_queue_s_of_the_cameras_frames(queue_s: float, fps: float, frames: int) -> None:
    assert RecorderConfig(queue_s=queue_s).queue_size(fps) == frames


@pytest.mark.parametrize("fps", [None, 0, -30, math.nan, math.inf, 1e9, True, "60"])
def test_a_camera_without_a_believable_rate_gets_the_fixed_size(fps: object) -> None:
    assert RecorderConfig().queue_size(fps) == UNKNOWN_RATE_FRAMES == 64


@given(st.integers(2, 10000), st.one_of(st.none(), st.floats(0.1, 1000)))
def test_queue_frames_overrides_the_rate(n: int, fps: float | None) -> None:
    assert RecorderConfig(queue_frames=n).queue_size(fps) == n


@pytest.mark.parametrize("bad", [{"queue_s": 0}, {"queue_s": "nan"}, {"queue_s": 61},
                                 {"queue_frames": 1}, {"frame_writeback": "sometimes"}])
def test_bad_values_are_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        parse_mapping(RecorderConfig, bad)


@pytest.mark.parametrize(("hold_s", "fps", "frames"), [
    (0.1, 60, 6),      # HD720 at 60 fps: 6 frames, 100 ms of a late recorder thread
    (0.1, 100, 10),
    (0.1, 15, 2),      # never fewer than 2
    (0.1, None, 4),    # no rate reported
    (0.1, math.nan, 4),
])
def test_the_frames_the_camera_holds(hold_s: float, fps: object, frames: int) -> None:
    assert RecorderConfig(camera_hold_s=hold_s).camera_hold(fps) == frames
