"""Append-only, crash-safe writers for session files, over a small filesystem boundary.

Every row is written and flushed to the OS as it arrives (so a ``kill -9`` loses nothing that
was handed to a writer), and :meth:`FileSystem.fsync` is called on a timer by the recorder (so a
power loss loses at most ``recorder.fsync_interval_s``). Frame files are written to a temporary
name and renamed, so a frame listed in ``frames.csv`` is always complete.

:class:`FileSystem` is the one place that touches the disk; tests replace it with a fake that
runs out of space (``tests/fakes/fs.py``), and a full disk surfaces as :class:`DiskFullError`.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import logging
import os
import shutil
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from youbotloc.errors import SessionError
from youbotloc.files import atomic_path

log = logging.getLogger(__name__)


class DiskFullError(SessionError, OSError):
    """The disk filled up (``ENOSPC``/``EDQUOT``) while writing a session."""


def _is_disk_full(err: OSError) -> bool:
    return err.errno in (errno.ENOSPC, errno.EDQUOT)


class FileSystem:
    """The disk as the recorder sees it: open for append, write whole files, free space."""

    def open_append(self, path: Path) -> IO[bytes]:
        """Open ``path`` for appending bytes (created if missing)."""
        return open(path, "ab", buffering=0)

    def write_file(self, path: Path, data: bytes) -> None:
        """Write ``data`` to ``path`` atomically (temporary name, then rename)."""
        with atomic_path(path, fsync=False) as tmp:  # synced on the recorder's schedule
            tmp.write_bytes(data)

    def remove(self, path: Path) -> None:
        """Delete ``path`` (missing is fine)."""
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass

    def free_bytes(self, path: Path) -> int:
        """Free space for an unprivileged user on the filesystem holding ``path``."""
        return int(shutil.disk_usage(path).free)

    def fsync(self, f: IO[bytes]) -> None:
        """Push ``f``'s data to the device."""
        os.fsync(f.fileno())


class _Appender:
    """Thread-safe line appender over a :class:`FileSystem` file, flushed per line."""

    def __init__(self, fs: FileSystem, path: Path) -> None:
        self.fs = fs
        self.path = path
        self._lock = threading.Lock()
        self._f: IO[bytes] | None = fs.open_append(path)
        self.lines = 0
        self.bytes = 0

    def _write(self, data: bytes) -> None:
        with self._lock:
            if self._f is None:
                raise SessionError(f"{self.path}: written after close")
            try:
                self._f.write(data)
            except OSError as err:
                if _is_disk_full(err):
                    raise DiskFullError(errno.ENOSPC, f"{self.path}: disk full") from err
                raise SessionError(f"{self.path}: cannot write: {err}") from err
            self.lines += 1
            self.bytes += len(data)

    def sync(self) -> None:
        """fsync the file (called periodically and at close)."""
        with self._lock:
            if self._f is not None:
                try:
                    self.fs.fsync(self._f)
                except OSError as err:  # a failing fsync must not kill the recording
                    log.warning("%s: fsync failed: %s", self.path, err)

    def close(self) -> None:
        self.sync()
        with self._lock:
            if self._f is not None:
                try:
                    self._f.close()
                except OSError as err:
                    log.warning("%s: close failed: %s", self.path, err)
                self._f = None


class CsvAppender(_Appender):
    """A CSV file with a fixed header; each :meth:`write` appends one flushed row.

    An existing file is refused (sessions are never appended to after the fact).
    """

    def __init__(self, fs: FileSystem, path: Path, columns: Sequence[str]) -> None:
        if path.exists():
            raise SessionError(f"{path}: already exists")
        super().__init__(fs, path)
        self.columns = tuple(columns)
        self._write(_csv_line(self.columns))
        self.lines = 0

    def write(self, row: Sequence[Any]) -> None:
        if len(row) != len(self.columns):
            raise ValueError(f"{self.path.name}: {len(row)} fields for {len(self.columns)} "
                             "columns")
        self._write(_csv_line(row))


class JsonlAppender(_Appender):
    """A JSON-lines file; each :meth:`write` appends one flushed object."""

    def write(self, obj: dict[str, Any]) -> None:
        self._write((json.dumps(obj, sort_keys=True, separators=(",", ":")) + "\n")
                    .encode("utf-8"))

    def text_writer(self) -> _TextSink:
        """A text file object whose ``write`` lands here (for foreign serialisers)."""
        return _TextSink(self)


class _TextSink(io.TextIOBase):
    def __init__(self, app: JsonlAppender) -> None:
        self._app = app

    def write(self, s: str) -> int:  # type: ignore[override]
        self._app._write(s.encode("utf-8"))
        return len(s)

    def flush(self) -> None:
        pass


def _csv_line(row: Sequence[Any]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(row)
    return buf.getvalue().encode("utf-8")


def write_json_atomic(path: Path, doc: Any, fs: FileSystem | None = None) -> None:
    """Write ``doc`` as indented JSON to ``path`` atomically."""
    data = (json.dumps(doc, indent=1, sort_keys=True, default=str) + "\n").encode("utf-8")
    try:
        (fs or FileSystem()).write_file(path, data)
    except OSError as err:
        if _is_disk_full(err):
            raise DiskFullError(errno.ENOSPC, f"{path}: disk full") from err
        raise SessionError(f"{path}: cannot write: {err}") from err
