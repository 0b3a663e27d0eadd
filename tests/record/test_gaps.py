"""Camera gap records in the session: from the camera's own events and ``gap_before_ns`` when
it reports them, from the recorder's 1 s fallback only for a camera that reports nothing.
Everything on the virtual clock; the expected times are worked out by hand in each test."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fakes.gap_cameras import StallingCamera, UnpluggedCamera
from tests.fakes.record_world import FakeArm, FakeBase, FakeWorld, recorder_config
from youbotloc.clock import NS_PER_S
from youbotloc.interfaces import Camera
from youbotloc.record.clocksync import ClockLink
from youbotloc.record.gaps import CameraGaps
from youbotloc.record.recorder import Devices, record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame

pytestmark = pytest.mark.timeout(60)


def _record(tmp_path: Path, w: FakeWorld, cam: Camera, duration_s: float = 6.0) -> Session:
    cfg = recorder_config()
    out = record_session(cfg, DeviceContext(cfg, w.clock), tmp_path / "s",
                         duration_s, devices=Devices(FakeBase(w), FakeArm(w), cam),
                         clock_link=ClockLink(None, w.clock))
    return Session.open(out)


def _kinds(s: Session, *kinds: str) -> list[dict]:
    return [e for e in s.events() if e["kind"] in kinds]


def test_gap_from_a_camera_that_reports_its_disconnect(tmp_path: Path) -> None:
    w = FakeWorld()
    t0 = w.clock.now_ns()
    ctx = DeviceContext(recorder_config(), w.clock)
    s = _record(tmp_path, w, UnpluggedCamera(ctx, fps=25, lose_at_s=2.0, down_s=1.5))
    # frames every 40 ms: the last before the loss at 1.96 s; the capture due at 2.00 s fails.
    # Reconnect tries at 2.25 (down), 2.75 (down), 3.75 s (back: 0.25, 0.5, 1.0 s backoff);
    # the first frame after it at 3.75 s, 1.79 s after the last one.
    gaps = _kinds(s, "gap", "gap_end")
    assert [(e["kind"], e["source"]) for e in gaps] == [("gap", "camera"),
                                                        ("gap_end", "camera")]
    assert gaps[0]["camera_t_ns"] - t0 == 2_000_000_000
    assert gaps[1]["gap_s"] == pytest.approx(1.79, abs=1e-9)
    assert gaps[1]["camera_t_ns"] - t0 == 3_750_000_000
    assert gaps[0]["t_ns"] < gaps[1]["t_ns"]
    # the camera's own events are there too, the reconnect before the gap's end
    order = [e["kind"] for e in s.events() if e["kind"].startswith(("camera_", "gap"))]
    assert order == ["camera_disconnected", "gap", "camera_reconnect_failed",
                     "camera_reconnected", "gap_end"]
    # and the frames say the same: none in (1.96, 3.75)
    t = (s.frames["t_ns"] - t0) / NS_PER_S
    inside = t[(t > 1.96 + 1e-9) & (t < 3.75 - 1e-9)]
    assert inside.size == 0 and (t <= 1.96 + 1e-9).sum() == 50


def test_fallback_gap_for_a_camera_that_reports_nothing(tmp_path: Path) -> None:
    w = FakeWorld()
    s = _record(tmp_path, w, StallingCamera(w.clock, fps=25, lose_at_s=2.0, down_s=1.5))
    # last frame at 1.96 s; the recorder waits 1 s: gap noted at 2.96 s; frames again at
    # 3.52 s (the first 40 ms grid time after 3.5 s): gap_s = 3.52 - 2.96 = 0.56 s
    gaps = _kinds(s, "gap", "gap_end")
    assert [(e["kind"], e["source"]) for e in gaps] == [("gap", "recorder"),
                                                        ("gap_end", "recorder")]
    t0 = s.meta["start"]["host_mono_ns"]
    assert gaps[0]["t_ns"] - t0 == 2_960_000_000
    assert gaps[1]["gap_s"] == pytest.approx(0.56, abs=1e-9)
    assert "camera_disconnected" not in {e["kind"] for e in s.events()}


def _frame(t_ns: int, **meta: object) -> Frame:
    import numpy as np
    return Frame(t_ns, "host_mono", 0, np.zeros((2, 2, 3), np.uint8), "sim", meta=meta)


def test_camera_source_ignores_the_timer_and_frames_without_gap_before() -> None:
    from youbotloc.clock import VirtualClock
    clock = VirtualClock(0)
    got: list[tuple[str, dict]] = []
    g = CameraGaps(True, clock, lambda kind, msg, **kw: got.append((kind, kw)))
    g.no_frame()  # a camera that reports events: the recorder's wait says nothing
    g.frame(_frame(5))
    g.camera_event("stamp_fallback", 6, "")
    assert got == []
    g.camera_event("disconnected", 7, "EIO")
    g.camera_event("disconnected", 8, "EIO")  # still the same gap
    g.frame(_frame(9, gap_before_ns=2_500_000_000))
    assert [k for k, _ in got] == ["gap", "gap_end"] and got[1][1]["gap_s"] == 2.5
    assert g.closed == 1 and g.source == "camera"


def test_recorder_source_ignores_camera_events() -> None:
    from youbotloc.clock import VirtualClock
    clock = VirtualClock(0)
    got: list[tuple[str, dict]] = []
    g = CameraGaps(False, clock, lambda kind, msg, **kw: got.append((kind, kw)))
    g.camera_event("disconnected", 1, "")
    g.frame(_frame(2, gap_before_ns=1))
    assert got == []
    g.no_frame()
    clock.advance(3 * NS_PER_S)
    g.no_frame()  # one gap, however long
    g.frame(_frame(4))
    assert [k for k, _ in got] == ["gap", "gap_end"] and got[1][1]["gap_s"] == 3.0
