"""A filesystem boundary that runs out of space (for the recorder's disk-full handling).

:class:`FillingFileSystem` wraps the real :class:`youbotloc.writers.FileSystem`: writes
go to the real files in ``tmp_path`` until ``budget`` bytes have been written, then every write
raises ``OSError(ENOSPC)`` exactly where the kernel would (``write(2)`` on a file, or creating a
frame file). ``free_bytes`` reports the budget left, or a fixed ``report_free`` to model a disk
whose free-space probe is wrong or stale (so the ENOSPC path itself is exercised).
"""

from __future__ import annotations

import errno
import io
import os
import threading
from pathlib import Path
from typing import IO, TYPE_CHECKING

from youbotloc.writers import FileSystem

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer


class _LimitedFile(io.FileIO):
    """A file opened for appending (unbuffered, as the real boundary opens it) whose writes
    draw on the filesystem's byte budget."""

    def __init__(self, fs: FillingFileSystem, path: Path) -> None:
        super().__init__(path, "ab")
        self.fs = fs

    def write(self, data: ReadableBuffer, /) -> int:
        self.fs.take(memoryview(data).nbytes)
        return super().write(data)


class FillingFileSystem(FileSystem):
    def __init__(self, budget: int, report_free: int | None = None) -> None:
        self.left = budget
        self.report_free = report_free
        self.enospc = 0
        self._lock = threading.Lock()

    def take(self, n: int) -> None:
        with self._lock:
            if n > self.left:
                self.enospc += 1
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.left -= n

    def open_append(self, path: Path) -> IO[bytes]:
        return _LimitedFile(self, path)

    def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
        self.take(len(data))
        super().write_file(path, data, write_out=write_out)

    def remove(self, path: Path) -> None:
        if path.exists():
            with self._lock:
                self.left += path.stat().st_size
        super().remove(path)

    def free_bytes(self, path: Path) -> int:
        return self.left if self.report_free is None else self.report_free
