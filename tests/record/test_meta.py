"""record/meta.py: session.json at the start and the end, and the counters."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fakes.record_world import FakeArm, FakeCamera, FakeWorld, recorder_config
from youbotloc.clock import VirtualClock
from youbotloc.record import session as fmt
from youbotloc.record.meta import (
    Counters,
    camera_geometry,
    end_meta,
    session_state,
    start_meta,
)


def test_camera_geometry_scales_with_the_stored_size() -> None:
    desc = {"fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480,
            "stereo": True, "baseline_m": 0.12}
    g = camera_geometry(desc, 0.5)
    # pixel centres: a centred principal point stays centred, (320 - 1) / 2
    assert g["intrinsics"] == {"fx": 250.0, "fy": 250.0, "cx": 159.5, "cy": 119.5,
                               "width": 320, "height": 240}
    assert g["stereo"] == {"baseline_m": 0.12}
    assert camera_geometry({"width": 640}, 1.0) == {}
    # a right eye without a baseline records no stereo block; non-finite intrinsics none
    assert camera_geometry({"stereo": True}, 1.0) == {}
    assert camera_geometry({**desc, "fx": float("nan"), "stereo": False}, 1.0) == {}


def test_session_state_by_stop_reason() -> None:
    assert [session_state(r) for r in ("duration", "stopped", "camera_end", "disk_full",
                                       "error")] == ["finished", "finished", "finished",
                                                     "disk_full", "error"]


def test_start_and_end_meta() -> None:
    w = FakeWorld()
    cfg = recorder_config()
    arm, cam = FakeArm(w), FakeCamera(w)
    q = [0.1, 0.2, 0.3, 0.4, 0.5]
    meta = start_meta(cfg, Path("/x/s1"), w.clock,
                      {"base": None, "arm": arm, "camera": cam}, q, None)
    assert meta["format"] == fmt.FORMAT and meta["version"] == fmt.VERSION
    assert meta["name"] == "s1" and meta["state"] == "recording"
    assert meta["devices"]["base"] is None and meta["devices"]["camera"]["plugin"] == "FakeCamera"
    assert meta["camera"]["mode"] == "FAKE" and meta["camera"]["width"] == 64
    assert meta["arm"] == {"q": q, "q_at": "start"}
    assert len(meta["camera_in_base"]) == 4
    assert meta["start"]["host_mono_ns"] == w.clock.now_ns()
    c = Counters(frames=3, rejected={"arm non_finite": 2})
    clock = VirtualClock(5)
    end_meta(meta, stop_reason="disk_full", counts=c.counts(),
             joint_q=[[0, 0, 0, 0, 0], [1, 1, 1, 1, 1], [3, 3, 3, 3, 3]], devices=None,
             offset_ms=1.5, clock=clock)
    assert meta["state"] == "disk_full" and meta["stop_reason"] == "disk_full"
    assert meta["counts"]["frames"] == 3
    assert meta["counts"]["rejected_readings"] == {"arm non_finite": 2}
    assert meta["arm"]["q_median"] == [1.0] * 5 and meta["arm"]["q"] == q
    assert meta["clock_offset_ms"] == 1.5 and meta["end"]["host_mono_ns"] == 5


def test_end_meta_takes_the_median_pose_when_none_was_read_at_the_start() -> None:
    meta: dict = {"arm": {"q": None, "q_at": "start"}}
    end_meta(meta, stop_reason="duration", counts={}, joint_q=[[1, 2, 3, 4, 5], [3, 4, 5, 6, 7]],
             devices={"base": None, "arm": None}, offset_ms=None, clock=VirtualClock(0))
    assert meta["arm"] == {"q": [2.0, 3.0, 4.0, 5.0, 6.0], "q_at": "median",
                           "q_median": [2.0, 3.0, 4.0, 5.0, 6.0]}
    assert "device_stats" not in meta and meta["state"] == "finished"


@pytest.mark.parametrize("n", [0, 7])
def test_counters_counts_are_a_copy(n: int) -> None:
    c = Counters(rejected={"base absurd": n})
    got = c.counts()
    got["rejected_readings"]["x"] = 1
    assert c.rejected == {"base absurd": n}
