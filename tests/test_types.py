"""youbotloc.types: a pose read back from its JSON line (the run's --jsonl and UDP format)."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.infer.sinks import pose_json
from youbotloc.types import PoseEstimate

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
ints = st.integers(-(2**63), 2**63 - 1)


@settings(max_examples=200, deadline=None)
@given(ints, st.text(max_size=12), finite, finite, finite,
       st.lists(finite, min_size=9, max_size=9), ints,
       st.sampled_from(["cnn", "geometric", "fused"]), ints, st.text(max_size=10), ints)
def test_a_pose_reads_back_from_the_line_the_sinks_write(
        t: int, clock: str, x: float, y: float, yaw: float, cov: list[float], lat: int,
        source: str, seq: int, fix_source: str, compute: int) -> None:
    pose = PoseEstimate(t, clock, x, y, yaw, tuple(cov), lat, source, seq, fix_source, compute)
    line = pose_json(pose)
    assert line is not None
    assert PoseEstimate.from_dict(json.loads(line)) == pose


def test_what_a_pose_line_must_hold() -> None:
    ok = {"t_ns": 5, "clock": "host_mono", "x": 1, "y": 2.5, "yaw": 0.1}
    assert PoseEstimate.from_dict({**ok, "a_newer_key": 1}) == PoseEstimate(
        5, "host_mono", 1.0, 2.5, 0.1)
    for bad, match in ((["not", "an object"], "JSON object"),
                       ({k: v for k, v in ok.items() if k != "yaw"}, "without 'yaw'"),
                       ({**ok, "t_ns": 5.5}, "'t_ns'.*an integer"),
                       ({**ok, "x": True}, "'x'.*a number"),
                       ({**ok, "clock": 3}, "'clock'.*a string"),
                       ({**ok, "covariance": [0.0] * 8}, "9 numbers")):
        with pytest.raises(ValueError, match=match):
            PoseEstimate.from_dict(bad)
