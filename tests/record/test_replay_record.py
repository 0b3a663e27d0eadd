"""Recording from a replay camera and a stereo camera, and the refusals that happen before
anything is recorded."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.fakes.fs import FillingFileSystem
from tests.fakes.record_world import FakeWorld, record_fake, recorder_config
from youbotloc.config import Config, loads_config
from youbotloc.errors import SessionError, UsageError
from youbotloc.record import session as fmt
from youbotloc.record.recorder import record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame

#: source capture times (ns) of the replayed sequence: 33 ms apart with one 100 ms hole
SRC_T = [10_000_000_000 + 33_000_000 * i for i in range(8)] + [10_331_000_000, 10_364_000_000]


def _replay_source(root: Path) -> tuple[Path, list[bytes]]:
    """A recorded-session-like source: frames.csv with capture times, JPEG frames, and depth
    PNGs in the same folder (the interleaving trap)."""
    (root / "frames").mkdir(parents=True)
    rows, blobs = ["file,t_ns"], []
    for i, t in enumerate(SRC_T):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:, : 4 + 6 * i] = 200
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 75])
        assert ok
        (root / "frames" / f"c{i:03d}.jpg").write_bytes(buf.tobytes())
        blobs.append(buf.tobytes())
        cv2.imwrite(str(root / "frames" / f"d{i:03d}.png"), np.full((48, 64), 1000, np.uint16))
        rows.append(f"frames/c{i:03d}.jpg,{t}")
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    return root, blobs


def _replay_config(path: Path, **params: object) -> Config:
    extra = "".join(f"\n    {k}: {json.dumps(v)}" for k, v in params.items())
    cfg = loads_config(f"camera:\n  plugin: replay\n  params:\n    path: {json.dumps(str(path))}"
                       f"\n    realtime: false{extra}\n"
                       "recorder:\n  min_free_disk_mb: 0\n  stop_free_disk_mb: 0\n")
    return cfg


def test_replay_records_without_sim_devices_and_ends_with_the_source(tmp_path: Path) -> None:
    src, blobs = _replay_source(tmp_path / "src")
    cfg = _replay_config(src)
    ctx = DeviceContext.for_config(cfg)
    out = record_session(cfg, ctx, tmp_path / "s", 600.0)
    s = Session.open(out)
    # (3) the replay ends the recording, cleanly, long before --duration
    assert s.state == "finished" and s.meta["stop_reason"] == "camera_end"
    kinds = [e["kind"] for e in s.events()]
    assert "camera_end" in kinds and "gap" not in kinds
    # (1) no simulated base or arm was started: no odometry, joints or ground truth
    assert s.meta["devices"]["base"] is None and s.meta["devices"]["arm"] is None
    assert s.base["t_ns"].size == 0 and s.joints["t_ns"].size == 0
    assert s.ground_truth is None
    # (2) stamps keep the source's spacing and order, on the host clock, after the start
    t = s.frames["t_ns"]
    assert t.size == len(SRC_T)
    assert np.array_equal(np.diff(t), np.diff(SRC_T))
    assert int(t[0]) >= s.meta["start"]["host_mono_ns"]
    assert s.frames["clock"][0] == "host_mono"
    # (5) the JPEG bytes are stored as they are, never encoded again
    stored = [s.frame_path(i).read_bytes() for i in range(len(s))]
    assert stored == blobs
    assert s.meta["counts"]["frames_stored_as_source"] == len(SRC_T)


def test_a_png_source_keeps_png_and_a_scaled_recording_encodes(tmp_path: Path) -> None:
    folder = tmp_path / "pngs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((30, 40, 3), 50 * i, np.uint8))
    cfg = _replay_config(folder)
    out = record_session(cfg, DeviceContext.for_config(cfg), tmp_path / "a", 60.0)
    s = Session.open(out)
    assert [Path(f).suffix for f in s.frames["file"]] == [".png"] * 3
    assert [s.frame_path(i).read_bytes() for i in range(3)] == \
        [(folder / f"{i}.png").read_bytes() for i in range(3)]
    import dataclasses
    scaled = dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, image_scale=0.5))
    out = record_session(scaled, DeviceContext.for_config(scaled), tmp_path / "b", 60.0)
    s = Session.open(out)
    assert [Path(f).suffix for f in s.frames["file"]] == [".jpg"] * 3
    img = cv2.imread(str(s.frame_path(0)))
    assert img is not None and img.shape == (15, 20, 3)
    assert s.meta["counts"]["frames_stored_as_source"] == 0


def test_replay_pattern_keeps_depth_pngs_out(tmp_path: Path) -> None:
    folder = tmp_path / "seq"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"rgb_{i}.jpg"), np.full((24, 32, 3), 40 * i, np.uint8))
        cv2.imwrite(str(folder / f"depth_{i}.png"), np.full((24, 32), 500, np.uint16))
    cfg = _replay_config(folder, pattern="rgb_*.jpg")
    out = record_session(cfg, DeviceContext.for_config(cfg), tmp_path / "s", 60.0)
    s = Session.open(out)
    assert len(s) == 4 and all(Path(f).suffix == ".jpg" for f in s.frames["file"])


def test_sim_stereo_writes_the_right_eye_and_its_geometry(tmp_path: Path) -> None:
    from youbotloc.sim.camera import SimCamera
    from youbotloc.sim.render import Intrinsics
    cfg = loads_config("camera:\n  plugin: sim\n  params: {stereo: true, resolution: [384, 108],"
                       " fps: 5}\nrecorder:\n  min_free_disk_mb: 0\n  stop_free_disk_mb: 0\n")
    out = record_session(cfg, DeviceContext.for_config(cfg), tmp_path / "s", 1.0)
    s = Session.open(out)
    assert s.state == "finished" and len(s) >= 3
    for i in range(len(s)):
        right = s.right_path(i)
        assert right is not None and right.name == s.frame_path(i).name
        assert right.parent.name == "right" and right.suffix == s.frame_path(i).suffix
        left_img, right_img = cv2.imread(str(s.frame_path(i))), cv2.imread(str(right))
        assert left_img is not None and right_img is not None
        assert right_img.shape == left_img.shape
    defaults = SimCamera.Config()
    k = Intrinsics.from_hfov(192, 108, defaults.hfov_deg)  # one eye of the 384x108 pair
    cam = s.meta["camera"]
    assert cam["stereo"] == {"baseline_m": defaults.baseline_m}
    assert s.stereo_baseline_m == defaults.baseline_m
    assert cam["intrinsics"] == {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                                 "width": 192, "height": 108}
    assert s.meta["counts"]["right_frames"] == len(s)
    # a mono session has neither
    mono = record_fake(tmp_path / "mono", 0.5)
    assert "stereo" not in Session.open(mono).camera
    assert Session.open(mono).stereo_baseline_m is None and Session.open(mono).right_path(0) \
        is None


@pytest.mark.parametrize("duration", [math.nan, math.inf, -1.0, 0.0])
def test_bad_duration_is_refused_before_anything_is_made(tmp_path: Path, duration: float
                                                        ) -> None:
    with pytest.raises(UsageError, match="--duration"):
        record_fake(tmp_path / "s", duration)
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("drive", ["vel:1e9,0,0", "vel:0,0,50", "vel:nan,0,0"])
def test_a_drive_the_base_would_refuse_is_refused_up_front(tmp_path: Path, drive: str) -> None:
    from tests.fakes.record_world import FakeBase

    class LimitedBase(FakeBase):
        """States its limits, as the real drivers and the sim base do (from their config)."""

        def velocity_limits(self) -> tuple[float, float]:
            return 0.8, 1.5

    w = FakeWorld()
    base = LimitedBase(w)
    with pytest.raises(UsageError, match="--drive"):
        record_fake(tmp_path / "s", 1.0, world=w, base=base, drive=drive)
    assert not (tmp_path / "s").exists()
    assert base.commands == []


def test_unwritable_output_is_one_error_and_leaves_nothing(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SessionError, match="cannot create the session folder"):
        record_fake(blocker / "s", 1.0)
    # the disk fills while the reserve is written: no RECORDING folder, no .reserve
    with pytest.raises(SessionError, match="cannot write the session"):
        record_fake(tmp_path / "full", 1.0, cfg=recorder_config(),
                    fs=FillingFileSystem(budget=100_000))
    assert not (tmp_path / "full").exists()
    assert not list(tmp_path.rglob(fmt.MARKER_FILE))


def test_camera_events_reach_events_jsonl(tmp_path: Path) -> None:
    from tests.fakes.record_world import FakeCamera
    from youbotloc.drivers.camera.base import CameraEvent
    w = FakeWorld()

    class Flaky(FakeCamera):
        """Reports a loss and a reconnect once, after ten frames were asked for."""

        def __init__(self, world: FakeWorld) -> None:
            super().__init__(world)
            self.asked = 0
            self.sent = False

        def pop_events(self) -> list[CameraEvent]:
            if self.sent or self.asked <= 10:
                return []
            self.sent = True
            return [CameraEvent(w.clock.now_ns(), "host_mono", "disconnected", "unplugged"),
                    CameraEvent(w.clock.now_ns(), "host_mono", "reconnected",
                                "after 2 attempt(s)", 1_500_000_000)]

        def next_frame(self, timeout_s: float = 1.0, *, after: int = -1) -> Frame | None:
            self.asked += 1
            return super().next_frame(timeout_s, after=after)
    out = record_fake(tmp_path / "s", 1.0, world=w, camera=Flaky(w))
    ev = {e["kind"]: e for e in Session.open(out).events()}
    assert ev["camera_disconnected"]["message"] == "unplugged"
    assert ev["camera_reconnected"]["gap_s"] == pytest.approx(1.5)
