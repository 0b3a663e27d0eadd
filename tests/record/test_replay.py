"""File replay (``camera.plugin: replay``): sessions, image folders, globs, videos.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.drivers.camera.v4l2world import T0, luma, take
from tests.fakes.cv2_capture import (
    VGA,
)
from youbotloc import registry
from youbotloc.clock import MonotonicClock, VirtualClock
from youbotloc.config import PluginSpec, loads_config, parse_mapping
from youbotloc.errors import (
    ConfigError,
    SessionError,
)
from youbotloc.record.replay import ReplayCamera, ReplayCameraConfig, plan_replay, read_frames_index
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame


def _image(value: int, size: tuple[int, int] = (48, 64)) -> np.ndarray:
    return np.full((*size, 3), value, np.uint8)


def _folder(path: Path, n: int, names: list[str] | None = None) -> list[Path]:
    path.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(n):
        f = path / (names[i] if names else f"{i:06d}.png")
        cv2.imwrite(str(f), _image(10 * i))
        files.append(f)
    return files


def _session(root: Path, times: list[int], extra: str = "") -> Path:
    _folder(root / "frames", len(times))
    lines = ["file,t_ns" + (",seq" if extra else "")]
    for i, t in enumerate(times):
        lines.append(f"frames/{i:06d}.png,{t}" + (f",{i}" if extra else ""))
    (root / "frames.csv").write_text("\n".join(lines) + "\n")
    return root


def replay(ctx: DeviceContext, **params: object) -> ReplayCamera:
    return ReplayCamera(parse_mapping(ReplayCameraConfig, params), ctx)


def drain(cam: ReplayCamera, timeout: float = 5.0) -> list[Frame]:
    out: list[Frame] = []
    seq = -1
    while True:
        f = cam.latest(timeout, newer_than=seq)
        if f is None:
            return out
        seq = f.seq
        out.append(f)


def test_image_folder_replays_in_name_order_at_the_given_fps(tmp_path: Path) -> None:
    _folder(tmp_path / "imgs", 3, names=["img10.png", "img2.png", "img1.png"])
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"), fps=10) as cam:
            frames = drain(cam)
            assert cam.finished
            assert cam.latest(1.0, newer_than=frames[-1].seq) is None
            events = cam.pop_events()
    assert [Path(f.meta["file"]).name for f in frames] == ["img1.png", "img2.png", "img10.png"]
    assert [int(f.image[0, 0, 0]) for f in frames] == [20, 10, 0]
    assert [f.t_ns - frames[0].t_ns for f in frames] == [0, 100_000_000, 200_000_000]
    assert all(f.stamp_source == "file" and f.clock == "host_mono" for f in frames)
    assert [f.meta["source_t_ns"] for f in frames] == [0, 100_000_000, 200_000_000]
    assert [e.kind for e in events] == ["end"]


@pytest.mark.parametrize("which", ["session", "frames", "csv"])
def test_session_frames_use_the_recorded_capture_times(tmp_path: Path, which: str) -> None:
    times = [5_000_000_000, 5_070_000_000, 5_100_000_000, 5_200_000_000]
    root = _session(tmp_path / "s1", times, extra="seq")
    path = {"session": root, "frames": root / "frames", "csv": root / "frames.csv"}[which]
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(path)) as cam:
            frames = drain(cam)
    assert [f.meta["source_t_ns"] for f in frames] == times
    assert [f.t_ns - frames[0].t_ns for f in frames] == [t - times[0] for t in times]
    assert frames[0].meta["source_clock"] == "host_mono"


def test_source_timestamps_and_speed(tmp_path: Path) -> None:
    times = [5_000_000_000, 5_100_000_000, 5_300_000_000]
    root = _session(tmp_path / "s", times)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(root), timestamps="source",
                    speed=2.0) as cam:
            start = clock.now_ns()
            frames = drain(cam)
            elapsed = clock.now_ns() - start
    assert [f.t_ns for f in frames] == times and frames[0].clock == "host_mono"
    assert 150_000_000 <= elapsed < 200_000_000  # 300 ms of recording at speed 2


def test_missing_listed_image_is_skipped_and_counted(tmp_path: Path) -> None:
    root = _session(tmp_path / "s", [1_000, 2_000, 3_000])
    (root / "frames" / "000001.png").unlink()
    with replay(DeviceContext(clock=MonotonicClock()), path=str(root), realtime=False) as cam:
        frames = drain(cam, timeout=2.0)
        stats = cam.stats
    assert [f.meta["index"] for f in frames] == [0, 2]
    assert frames[1].dropped_before == 1 and stats.dropped == 1


def test_as_fast_as_possible_delivers_every_frame_to_a_slow_consumer(tmp_path: Path) -> None:
    _folder(tmp_path / "imgs", 6)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"),
                    realtime=False) as cam:
            frames, seq = [], -1
            while (f := cam.latest(1.0, newer_than=seq)) is not None:
                frames.append(f)
                seq = f.seq
                clock.sleep(0.5)  # much slower than 15 fps
            stats = cam.stats
    assert [f.meta["index"] for f in frames] == list(range(6))
    assert stats.skipped == 0 and stats.new == 6


def test_loop_keeps_counting_and_time_moving(tmp_path: Path) -> None:
    _folder(tmp_path / "imgs", 3)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs"), fps=10,
                    loop=True) as cam:
            frames = take(cam, 7)
    assert [f.meta["loop"] for f in frames] == [0, 0, 0, 1, 1, 1, 2]
    assert [f.meta["index"] for f in frames] == [0, 1, 2, 0, 1, 2, 0]
    steps = np.diff([f.t_ns for f in frames])
    assert (steps == 100_000_000).all()


def test_video_file_with_side_by_side_frames(tmp_path: Path) -> None:
    path = tmp_path / "zed.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 20, VGA)
    for i in range(5):
        img = np.zeros((VGA[1], VGA[0], 3), np.uint8)
        img[:, : VGA[0] // 2] = 40 + 20 * i
        img[:, VGA[0] // 2:] = 250
        writer.write(img)
    writer.release()
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(path), both_eyes=True) as cam:
            frames = drain(cam)
            n = len(cam)
            desc = cam.describe()
    assert n == 5 and desc["source"] == "video" and desc["fps"] == 20
    assert [f.meta["index"] for f in frames] == list(range(5))
    assert all(f.image.shape == (376, 672, 3) for f in frames)
    assert [abs(luma(f.image) - (40 + 20 * i)) <= 3 for i, f in enumerate(frames)] == [True] * 5
    assert frames[0].right is not None and luma(frames[0].right) >= 245
    assert [f.meta["source_t_ns"] for f in frames] == [i * 50_000_000 for i in range(5)]


def test_replay_registry_and_path_errors(tmp_path: Path) -> None:
    ctx = DeviceContext(clock=MonotonicClock())
    cam = registry.create("camera", PluginSpec("replay", {"path": str(tmp_path)}), ctx)
    with pytest.raises(ConfigError, match="holds no images"):
        cam.open()
    with pytest.raises(ConfigError, match="does not exist"):
        replay(ctx, path=str(tmp_path / "nope")).open()
    bogus = tmp_path / "notes.txt"
    bogus.write_text("hello")
    with pytest.raises(ConfigError, match="not a video OpenCV can read"):
        replay(ctx, path=str(bogus)).open()
    with pytest.raises(ConfigError, match="missing required key 'path'"):
        parse_mapping(ReplayCameraConfig, {})


@pytest.mark.parametrize("text,match", [
    ("name,time\na.png,1\n", r"frames.csv:1: expected columns file,t_ns"),
    ("file,t_ns\na.png,1\nb.png,1.5e9\nc.png,3\n", r"frames.csv:3: t_ns: .*'1.5e9'"),
    ("file,t_ns\n", "no frames listed"),
])
def test_bad_frames_index(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "frames.csv").write_text(text)
    with pytest.raises(SessionError, match=match):
        plan_replay(tmp_path)


def test_torn_last_line_of_a_killed_recording_is_dropped(tmp_path: Path) -> None:
    (tmp_path / "frames.csv").write_text("file,t_ns\nframes/0.jpg,10\nframes/1.jpg,20\nframes/2.j")
    assert [t for _, t, _ in read_frames_index(tmp_path / "frames.csv")] == [10, 20]


def test_frames_index_reader_keeps_extra_columns(tmp_path: Path) -> None:
    (tmp_path / "frames.csv").write_text("file,t_ns,clock,seq\nframes/0.jpg,12,host_mono,0\n")
    ((path, t, extra),) = read_frames_index(tmp_path / "frames.csv")
    assert path == tmp_path / "frames/0.jpg" and t == 12
    assert extra == {"clock": "host_mono", "seq": 0}
    assert plan_replay(tmp_path).source_clock == "host_mono"


def test_doctor_checks_a_replay_source(tmp_path: Path) -> None:
    root = _session(tmp_path / "s", [1, 2, 3])

    def checks(params: str) -> dict:
        cfg = loads_config(f"camera:\n  plugin: replay\n  params:\n{params}", "robot.yaml")
        return {c.name: c for c in ReplayCamera.doctor_checks("camera", cfg.camera, cfg)}
    c = checks(f"    path: {root}\n")
    assert c["replay source"].status == "ok" and "3 frames" in c["replay source"].detail
    (root / "frames" / "000002.png").unlink()
    assert checks(f"    path: {root}\n")["replay source"].status == "warn"
    c = checks(f"    path: {tmp_path / 'nothing'}\n")
    assert c["replay source"].status == "fail" and "does not exist" in c["replay source"].detail
    c = checks(f"    path: {root}\n    speed: -1\n")
    assert c["camera replay params"].status == "fail" and "robot.yaml:5" in c[
        "camera replay params"].detail
    _folder(tmp_path / "mixed", 2, names=["0.jpg", "1.jpg"])
    cv2.imwrite(str(tmp_path / "mixed" / "9.png"), _image(1))
    c = checks(f"    path: {tmp_path / 'mixed'}\n    pattern: '*.png'\n")
    assert c["replay source"].detail == "1 frames, 15 fps"  # the pattern is the doctor's too


# --- replay refusals ---------------------------------------------------------------------------

def test_pattern_picks_the_colour_frames_of_a_mixed_folder(tmp_path: Path,
                                                           caplog: pytest.LogCaptureFixture
                                                           ) -> None:
    folder = tmp_path / "seq"
    _folder(folder, 3, names=["0.jpg", "1.jpg", "2.jpg"])
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64), 1000 * i, np.uint16))
    with caplog.at_level("WARNING"):
        assert len(plan_replay(folder).items) == 6  # every image file, with a warning
    assert "mixes .jpg and .png" in caplog.text and "pattern" in caplog.text
    plan = plan_replay(folder, pattern="*.jpg")
    assert [None if i.file is None else i.file.name for i in plan.items] == \
        ["0.jpg", "1.jpg", "2.jpg"]
    with pytest.raises(ConfigError, match="matches no image"):
        plan_replay(folder, pattern="*.bmp")
    with pytest.raises(ConfigError, match="relative"):
        plan_replay(folder, pattern="../*.jpg")
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(folder), pattern="*.jpg") as cam:
            assert len(drain(cam)) == 3


@pytest.mark.parametrize("realtime", [False, True])
def test_replay_stamps_keep_the_source_spacing_from_the_first_request(tmp_path: Path,
                                                                      realtime: bool) -> None:
    times = [5_000_000_000, 5_033_000_000, 5_066_000_000, 5_166_000_000, 5_199_000_000]
    root = _session(tmp_path / "s", times)
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(root), realtime=realtime) as cam:
            clock.sleep(2.5)  # the consumer starts late (devices still opening)
            asked = clock.now_ns()
            frames = drain(cam)
    t = [f.t_ns for f in frames]
    assert t[0] >= asked and t[0] - asked < 10_000_000
    assert np.diff(t).tolist() == np.diff(times).tolist()


def test_replayed_files_carry_their_bytes_unless_split(tmp_path: Path) -> None:
    _folder(tmp_path / "imgs", 2, names=["a.jpg", "b.png"])
    clock = VirtualClock(T0)
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "imgs")) as cam:
            frames = drain(cam)
    assert [f.meta["source_format"] for f in frames] == ["jpeg", "png"]
    assert [f.meta["source_bytes"] for f in frames] == [
        (tmp_path / "imgs" / n).read_bytes() for n in ("a.jpg", "b.png")]
    cv2.imwrite(str(tmp_path / "sbs.jpg"), np.zeros((VGA[1], VGA[0], 3), np.uint8))
    with clock.participant():
        with replay(DeviceContext(clock=clock), path=str(tmp_path / "sbs.jpg")) as cam:
            f = drain(cam)[0]
    assert f.image.shape == (376, 672, 3) and "source_bytes" not in f.meta


def test_frames_index_is_read_by_the_session_reader(tmp_path: Path) -> None:
    """A recorded frames.csv with the session's columns; its errors name the file and line."""
    header = "file,t_ns,clock,seq,stamp_source,dropped_before,cam_new,cam_duplicate," \
             "cam_dropped,rec_dropped,width,height\n"
    (tmp_path / "frames.csv").write_text(
        header + "frames/000000.jpg,100,host_mono,0,sim,0,1,0,0,0,64,48\n"
        "frames/000001.jpg,133,host_mono,1,sim,2,2,0,2,0,64,48\n"
        "frames/000002.jpg,166,host_mono,2,si")  # killed while writing the last row
    rows = read_frames_index(tmp_path / "frames.csv")
    assert [(p.name, t) for p, t, _ in rows] == [("000000.jpg", 100), ("000001.jpg", 133)]
    assert rows[1][2]["dropped_before"] == 2 and rows[1][2]["stamp_source"] == "sim"
    (tmp_path / "frames.csv").write_text("file,t_ns,seq\na.png,1,0\nb.png,2,x\nc.png,3,2\n")
    with pytest.raises(SessionError, match=r"frames.csv:3: seq"):
        read_frames_index(tmp_path / "frames.csv")
    (tmp_path / "frames.csv").write_text("file,t_ns\na.png,1\n,2\nc.png,3\n")
    with pytest.raises(SessionError, match=r"frames.csv:3: empty file name"):
        read_frames_index(tmp_path / "frames.csv")
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(SessionError, match="cannot read"):
        read_frames_index(tmp_path / "dir.csv")
