"""The recorder's encoders: JPEG/PNG encoding and the frame writes.

The camera thread puts :class:`FrameItem` s on a bounded queue; ``recorder.encode_workers``
threads run :meth:`FrameEncoder.loop`: encode (or keep a replayed file's bytes as they are),
write the frame file atomically (:func:`youbotloc.files.atomic_path`: a hidden temporary beside it,
then renamed; gone again if the write fails), and only then append its row to ``frames.csv``,
so a listed frame is always complete.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbotloc.config.recorder import RecorderConfig
from youbotloc.errors import SessionError
from youbotloc.images import encode_image
from youbotloc.record import session as fmt
from youbotloc.record.meta import Counters
from youbotloc.types import Frame
from youbotloc.writers import DiskFullError, FileSystem

log = logging.getLogger(__name__)

#: frame files written before the oldest one's pages are dropped from the page cache: about
#: 2 s at HD720 stereo 60 fps, long enough for its write-out (started as it was written) to end
DROP_AFTER = 256


@dataclass
class FrameItem:
    """One frame on its way to the encoders, with the counters as they stood when taken."""

    index: int
    frame: Frame
    cam_new: int
    cam_dup: int
    cam_dropped: int
    rec_dropped: int


class FrameEncoder:
    """What the encoder workers share: the queue, the session folder, the counters.

    Args:
        rc: the ``recorder:`` settings (format, quality, scale).
        out: the session folder.
        fs: the filesystem boundary.
        frames: the queue the camera thread fills (``None`` ends one worker).
        counters: the session's counters.
        write_row: appends one ``frames.csv`` row (raises :class:`DiskFullError`).
        request_stop: stops the recording (``"disk_full"``).
        draining: true when queued frames must be dropped unwritten (the disk is full).
    """

    def __init__(self, rc: RecorderConfig, out: Path, fs: FileSystem,
                 frames: queue.Queue[FrameItem | None], counters: Counters,
                 write_row: Callable[[Sequence[Any]], None],
                 request_stop: Callable[[str], None], draining: Callable[[], bool]) -> None:
        self.rc = rc
        self.out = out
        self.fs = fs
        self.queue = frames
        self.counters = counters
        self.write_row = write_row
        self.request_stop = request_stop
        self.draining = draining
        self._right_dir = False
        # frame files written with recorder.frame_writeback = early, oldest first: their clean
        # pages are dropped from the page cache once DROP_AFTER more have been written
        self._written: collections.deque[Path] = collections.deque()

    def loop(self) -> None:
        """One worker: encode and write queued frames until it takes a ``None``."""
        c = self.counters
        while True:
            item = self.queue.get()
            if item is None:
                return
            if self.draining():
                continue  # drain without writing
            f = item.frame
            data, image_format = self.frame_bytes(f)
            ext = "png" if image_format == "png" else "jpg"
            name = f"{fmt.FRAMES_DIR}/{item.index:06d}.{ext}"
            files = [(name, data)]
            if f.right is not None:  # the right eye: same file name, same encoding
                right = encode_image(f.right, image_format, self.rc.jpeg_quality,
                                     self.rc.image_scale)
                files.append((f"{fmt.RIGHT_DIR}/{Path(name).name}", right))
            if not self.write_files(files):
                continue
            h, w = f.image.shape[:2]
            sc = self.rc.image_scale
            if sc != 1.0:
                w, h = max(1, round(w * sc)), max(1, round(h * sc))
            try:
                self.write_row([name, f.t_ns, f.clock, f.seq, f.stamp_source, f.dropped_before,
                                item.cam_new, item.cam_dup, item.cam_dropped, item.rec_dropped,
                                w, h])
            except DiskFullError:
                continue
            with c.lock:
                c.frames += 1
                c.bytes += sum(len(d) for _, d in files)
                c.cam_dropped = item.cam_dropped
                c.passthrough += data is f.meta.get("source_bytes")
                c.right += f.right is not None

    def frame_bytes(self, f: Frame) -> tuple[bytes, str]:
        """The bytes to store for ``f`` and their format: a replayed JPEG/PNG file as it is
        (never encoded again) when it is stored unscaled, else ``recorder.image_format``."""
        src, kind = f.meta.get("source_bytes"), f.meta.get("source_format")
        if isinstance(src, bytes) and kind in ("jpeg", "png") and self.rc.image_scale == 1.0:
            return src, str(kind)
        return (encode_image(f.image, self.rc.image_format, self.rc.jpeg_quality,
                             self.rc.image_scale), self.rc.image_format)

    def write_files(self, files: list[tuple[str, bytes]]) -> bool:
        """Write each (relative name, bytes) atomically; False on a full disk (stop)."""
        early = self.rc.frame_writeback == "early"
        for name, data in files:
            if name.startswith(fmt.RIGHT_DIR + "/") and not self._right_dir:
                (self.out / fmt.RIGHT_DIR).mkdir(exist_ok=True)
                self._right_dir = True
            try:
                self.fs.write_file(self.out / name, data, write_out=early)
            except OSError as err:
                if err.errno in (28, 122):  # ENOSPC, EDQUOT (atomic_path removed its temporary)
                    self.request_stop("disk_full")
                    return False
                raise SessionError(f"{name}: cannot write: {err}") from err
            if early:
                self._release(self.out / name)
        return True

    def _release(self, path: Path) -> None:
        """Note ``path`` as written; drop the page cache of the one written DROP_AFTER files
        ago (by then its write-out, started as it was written, has finished)."""
        self._written.append(path)  # deque appends and pops are atomic across the workers
        if len(self._written) > DROP_AFTER:
            try:
                old = self._written.popleft()
            except IndexError:  # another worker took it
                return
            self.fs.drop_cached(old)

    def stop_workers(self, workers: list[threading.Thread]) -> None:
        """Let the encoders finish the queue, then end them (a dead encoder cannot block)."""
        deadline = time.monotonic() + 30.0
        pending = len(workers)
        while pending and time.monotonic() < deadline:
            if not any(th.is_alive() for th in workers):
                break
            try:
                self.queue.put(None, timeout=0.1)
                pending -= 1
            except queue.Full:
                continue
        for th in workers:
            th.join(timeout=max(0.1, deadline - time.monotonic()))
        dropped = 0
        while True:  # frames left behind by dead encoders
            try:
                item = self.queue.get_nowait()
            except queue.Empty:
                break
            dropped += item is not None
        if dropped:
            with self.counters.lock:
                self.counters.rec_dropped += dropped
            log.warning("%d queued frame(s) were not written", dropped)
