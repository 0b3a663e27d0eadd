"""Round trips of every file the recorder writes, and the reader's crash tolerance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.fakes.record_world import VIEWING_Q, FakeWorld, record_fake
from youbotloc.errors import SessionError
from youbotloc.record import session as fmt
from youbotloc.record.session import Session, read_table, unfinished_sessions
from youbotloc.writers import CsvAppender, FileSystem, JsonlAppender


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FakeWorld]:
    world = FakeWorld()
    out = record_fake(tmp_path_factory.mktemp("rec") / "s", 4.0, world=world)
    return out, world


def test_every_file_round_trips(recorded: tuple[Path, FakeWorld]) -> None:
    out, world = recorded
    s = Session.open(out)
    assert s.finished and s.state == "finished"
    assert not (out / fmt.MARKER_FILE).exists()
    # frames: 30 fps for 4 s, inclusive of both ends
    fr = s.frames
    assert fr["t_ns"].size == 121
    assert np.all(np.diff(fr["t_ns"]) == world.clock.now_ns() * 0 + int(1e9 / 30))
    assert set(fr["clock"]) == {"host_mono"}
    assert fr["width"][0] == 64 and fr["height"][0] == 48
    import cv2
    img = cv2.imread(str(s.frame_path(10)))
    assert img is not None and img.shape == (48, 64, 3)
    # the recorded image is the one the camera made at that time (brightness encodes x)
    p = world.pose(int(fr["t_ns"][10]))
    assert abs(int(img[40, 40, 0]) - int(128 + 50 * p.x) % 256) <= 3
    # base: remote stamps, corrected local stamps, odometry
    b = s.base
    assert b["t_ns"].size == 401
    assert set(b["clock"]) == {"remote"}
    # the remote clock is 350 ms ahead: corrected time = read time (zero-latency fake), up to
    # the 20 ppm drift the live fit only models after 5 s of measurements (80 us at 4 s)
    assert np.all(np.abs(b["t_local_ns"] - b["t_read_ns"]) <= 81_000)
    assert np.all(np.abs(b["t_ns"] - b["t_local_ns"] - 350_000_000) < 200_000)
    assert b["ticks_lf"][5] == -b["ticks_rf"][5]
    t_host = b["t_read_ns"][100]
    assert b["x"][100] == pytest.approx(world.pose(int(t_host)).x, abs=1e-6)
    # joints
    j = s.joints
    assert j["t_ns"].size == 41
    assert tuple(j[f"q{i}"][0] for i in range(1, 6)) == pytest.approx(VIEWING_Q)
    assert s.arm_pose == pytest.approx(VIEWING_Q)
    # ground truth
    g = s.ground_truth
    assert g is not None and g["t_ns"].size == 401 and set(g["clock"]) == {"host_mono"}
    assert g["yaw"][200] == pytest.approx(world.pose(int(g["t_ns"][200])).yaw, abs=1e-7)
    # clock log: one at start, every 2 s, one at stop
    ms = s.clock_measurements()
    assert len(ms) >= 3
    assert all(m.offset_ns >= 350_000_000 for m in ms)
    model = s.clock_model()
    assert model.to_local(int(b["t_ns"][50])) == pytest.approx(int(b["t_read_ns"][50]), abs=1e5)
    # events and metadata
    kinds = [e["kind"] for e in s.events()]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    meta = json.loads((out / fmt.META_FILE).read_text())
    assert meta["format"] == fmt.FORMAT and meta["state"] == "finished"
    assert meta["counts"]["frames"] == 121
    assert meta["camera"]["mode"] == "FAKE" and meta["camera"]["calibration"] == {"fx": 350.0}
    assert meta["config"]["recorder"]["image_format"] == "jpeg"
    assert len(meta["camera_in_base"]) == 4
    assert meta["start"]["clock"] == "host_mono"
    assert meta["end"]["host_mono_ns"] > meta["start"]["host_mono_ns"]
    assert "youbotloc" in meta["software"]
    assert s.summary()["duration_s"] == pytest.approx(4.0)


def test_png_frames(tmp_path: Path) -> None:
    from tests.fakes.record_world import recorder_config
    out = record_fake(tmp_path / "s", 0.5, cfg=recorder_config(image_format="png"))
    s = Session.open(out)
    assert all(str(f).endswith(".png") for f in s.frames["file"])
    import cv2
    img = cv2.imread(str(s.frame_path(0)))
    assert img is not None and img.shape == (48, 64, 3)


def test_refuses_to_overwrite(recorded: tuple[Path, FakeWorld]) -> None:
    out, _ = recorded
    with pytest.raises(SessionError, match="refusing to overwrite"):
        record_fake(out, 1.0)


def test_torn_last_line_is_dropped(tmp_path: Path) -> None:
    fs = FileSystem()
    a = CsvAppender(fs, tmp_path / "t.csv", fmt.GROUND_TRUTH_COLUMNS)
    a.write([1, "host_mono", 0.5, 1.5, 0.1])
    a.write([2, "host_mono", 0.6, 1.6, 0.2])
    a.close()
    with open(tmp_path / "t.csv", "ab") as f:
        f.write(b"3,host_mo")  # killed mid-row
    cols, torn = read_table(tmp_path / "t.csv", fmt.GROUND_TRUTH_COLUMNS)
    assert torn == 1
    assert cols["t_ns"].tolist() == [1, 2]
    assert cols["x"].tolist() == [0.5, 0.6]


def test_corrupt_middle_line_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "t.csv").write_text("t_ns,clock,x,y,yaw\n1,host_mono,x,0,0\n2,host_mono,0,0,0\n")
    with pytest.raises(SessionError, match=r"t\.csv:2"):
        read_table(tmp_path / "t.csv", fmt.GROUND_TRUTH_COLUMNS)


def test_wrong_header_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "t.csv").write_text("a,b\n1,2\n")
    with pytest.raises(SessionError, match="expected columns"):
        read_table(tmp_path / "t.csv", fmt.GROUND_TRUTH_COLUMNS)


def test_jsonl_round_trip_and_torn_line(tmp_path: Path) -> None:
    a = JsonlAppender(FileSystem(), tmp_path / "e.jsonl")
    a.write({"kind": "x", "n": 1})
    a.write({"kind": "y", "n": 2})
    a.close()
    with open(tmp_path / "e.jsonl", "ab") as f:
        f.write(b'{"kind": "z", "n"')
    assert fmt.read_jsonl(tmp_path / "e.jsonl") == [{"kind": "x", "n": 1}, {"kind": "y", "n": 2}]


def test_killed_session_reads_as_unfinished(tmp_path: Path) -> None:
    out = record_fake(tmp_path / "s", 1.0)
    (out / fmt.MARKER_FILE).write_text("recording\n")  # as if the recorder never finished
    (out / "frames" / "000003.jpg").unlink()  # the frame being written when killed
    (out / "frames" / "000005.jpg").write_bytes(b"")  # lost by a power cut before writeback
    s = Session.open(out)
    assert not s.finished and s.state == "unfinished"
    assert s.frames["t_ns"].size == 29  # listed frames whose file is gone or empty are skipped
    assert unfinished_sessions(tmp_path) == [out]


def test_not_a_session(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="no such session"):
        Session.open(tmp_path / "nope")
    with pytest.raises(SessionError, match="not a youbotloc session"):
        Session.open(tmp_path)
    (tmp_path / "session.json").write_text('{"format": "other"}')
    with pytest.raises(SessionError, match="not a youbotloc session file"):
        Session.open(tmp_path)
    (tmp_path / "session.json").write_text('{"format": "youbotloc-session", "version": 99}')
    with pytest.raises(SessionError, match="newer"):
        Session.open(tmp_path)


def test_a_complete_malformed_last_row_is_corruption_not_torn(tmp_path: Path) -> None:
    # only a last line *without* its newline is torn (youbotloc.files.read_log)
    (tmp_path / "t.csv").write_text("t_ns,clock,x,y,yaw\n1,host_mono,0,0,0\n2,host_mo\n")
    with pytest.raises(SessionError, match=r"t\.csv:3: expected 5 fields, got 2"):
        read_table(tmp_path / "t.csv", fmt.GROUND_TRUTH_COLUMNS)
    (tmp_path / "e.jsonl").write_text('{"k": 1}\n{"k": \n')
    with pytest.raises(SessionError, match=r"e\.jsonl:2: corrupt line"):
        fmt.read_jsonl(tmp_path / "e.jsonl")
