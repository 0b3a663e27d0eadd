"""record/encode.py: encoding, replayed bytes kept as they are, atomic frame writes."""

from __future__ import annotations

import errno
import queue
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.fakes.record_world import recorder_config
from youbotloc.errors import SessionError
from youbotloc.record import session as fmt
from youbotloc.record.encode import FrameEncoder, FrameItem, encode_image
from youbotloc.record.meta import Counters
from youbotloc.types import Frame
from youbotloc.writers import FileSystem


def _image() -> np.ndarray:
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :32] = (10, 120, 240)
    return img


def _decode(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return np.asarray(img)


def test_png_is_lossless_and_jpeg_close_and_scale_resizes() -> None:
    img = _image()
    assert np.array_equal(_decode(encode_image(img, "png", 90)), img)
    j = _decode(encode_image(img, "jpeg", 95))
    assert j.shape == img.shape and np.abs(j.astype(int) - img).mean() < 3.0
    assert _decode(encode_image(img, "jpeg", 95, 0.5)).shape == (24, 32, 3)


class _DiskFull(FileSystem):
    def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")


def _encoder(tmp_path: Path, fs: FileSystem | None = None, **rc: Any
             ) -> tuple[FrameEncoder, queue.Queue[FrameItem | None], list[Sequence[object]],
                        list[str]]:
    cfg = recorder_config(**rc)
    (tmp_path / fmt.FRAMES_DIR).mkdir()
    q: queue.Queue[FrameItem | None] = queue.Queue()
    rows: list[Sequence[object]] = []
    stops: list[str] = []
    enc = FrameEncoder(cfg.recorder, tmp_path, fs or FileSystem(), q, Counters(),
                       rows.append, stops.append, lambda: False)
    return enc, q, rows, stops


def test_workers_write_files_then_rows(tmp_path: Path) -> None:
    enc, q, rows, _ = _encoder(tmp_path, image_format="png", image_scale=0.5)
    src = encode_image(_image(), "jpeg", 90)
    f1 = Frame(5, "host_mono", 3, _image(), "v4l2_buffer", right=_image())
    f2 = Frame(6, "host_mono", 4, _image(), "file",
               meta={"source_bytes": src, "source_format": "jpeg"})
    q.put(FrameItem(0, f1, 1, 0, 0, 0))
    q.put(FrameItem(1, f2, 2, 0, 1, 0))
    th = threading.Thread(target=enc.loop)
    th.start()
    enc.stop_workers([th])
    assert not th.is_alive()
    assert rows[0] == ["frames/000000.png", 5, "host_mono", 3, "v4l2_buffer", 0, 1, 0, 0, 0,
                       32, 24]
    assert (tmp_path / "frames/000000.png").is_file()
    assert (tmp_path / fmt.RIGHT_DIR / "000000.png").is_file()
    # scaled: a replayed JPEG is encoded again (to png here)
    assert rows[1][0] == "frames/000001.png"
    c = enc.counters
    assert c.frames == 2 and c.right == 1 and c.passthrough == 0 and c.cam_dropped == 1


def test_unscaled_replayed_bytes_are_stored_as_they_are(tmp_path: Path) -> None:
    enc, *_ = _encoder(tmp_path, image_format="png")
    src = b"\xff\xd8 not decoded"
    f = Frame(1, "file", 0, _image(), "file", meta={"source_bytes": src, "source_format": "jpeg"})
    data, kind = enc.frame_bytes(f)
    assert data is src and kind == "jpeg"


def test_a_full_disk_stops_and_other_write_errors_raise(tmp_path: Path) -> None:
    enc, _, _, stops = _encoder(tmp_path, fs=_DiskFull())
    assert enc.write_files([("frames/000000.jpg", b"x")]) is False and stops == ["disk_full"]

    class _Broken(FileSystem):
        def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
            raise OSError(errno.EIO, "I/O error")

    (tmp_path / "b").mkdir()
    enc2, *_ = _encoder(tmp_path / "b", fs=_Broken())
    with pytest.raises(SessionError, match="cannot write"):
        enc2.write_files([("frames/000000.jpg", b"x")])


class _Recording(FileSystem):
    def __init__(self) -> None:
        self.write_out: list[bool] = []
        self.dropped: list[str] = []

    def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
        self.write_out.append(write_out)
        super().write_file(path, data, write_out=write_out)

    def drop_cached(self, path: Path) -> None:
        self.dropped.append(path.name)


@pytest.mark.parametrize("mode", ["early", "kernel"])
def test_frame_writeback_drops_the_oldest_frames_pages(tmp_path: Path, mode: str) -> None:
    from youbotloc.record.encode import DROP_AFTER

    fs = _Recording()
    enc, *_ = _encoder(tmp_path, fs=fs, frame_writeback=mode)
    n = DROP_AFTER + 3
    for i in range(n):
        assert enc.write_files([(f"frames/{i:06d}.jpg", b"x")])
    assert fs.write_out == [mode == "early"] * n
    # the pages of a frame go once DROP_AFTER newer ones were written, oldest first
    assert fs.dropped == (["000000.jpg", "000001.jpg", "000002.jpg"] if mode == "early" else [])
