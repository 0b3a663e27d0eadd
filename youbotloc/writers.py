"""Append-only, crash-safe writers for session and run files, over a small filesystem boundary.

Every row is written and flushed to the OS as it arrives (so a ``kill -9`` loses nothing that
was handed to a writer), and :meth:`FileSystem.fsync` is called on a timer by the recorder (so a
power loss loses at most ``recorder.fsync_interval_s``). Frame files are written to a temporary
name and renamed, so a frame listed in ``frames.csv`` is always complete.

:class:`FileSystem` is the one place that touches the disk; tests replace it with a fake that
runs out of space (``tests/fakes/fs.py``), and a full disk surfaces as :class:`DiskFullError`.

An ``events.jsonl`` line is one :func:`event_record`: the recorder writes one per session and
``youbotloc run --events FILE`` one per run, through :class:`EventLogHandler`, which turns every
log record that names an event kind (``log.warning(..., extra=event("odometry_gap", gap_s=1.5))``)
into a line, so the journal and the events file are written from the same call.
"""

from __future__ import annotations

import contextlib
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

from youbotloc.clock import Clock
from youbotloc.errors import SessionError, YoubotlocError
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

    def write_file(self, path: Path, data: bytes, *, write_out: bool = False) -> None:
        """Write ``data`` to ``path`` atomically (temporary name, then rename).

        With ``write_out`` the kernel is told at once that the file will not be read back
        (``posix_fadvise(DONTNEED)``): its write-out to the device starts now, on this thread,
        instead of in the kernel's periodic bursts of gigabytes of dirty pages, which stall
        every writer of the process for seconds (see :meth:`drop_cached` for the pages left).
        """
        with atomic_path(path, fsync=False) as tmp:  # synced on the recorder's schedule
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
                if write_out:
                    _advise_dontneed(fd)
            finally:
                os.close(fd)

    def drop_cached(self, path: Path) -> None:
        """Drop ``path``'s clean pages from the page cache (a frame written a while ago: its
        write-out has finished). Best effort: a file gone or a filesystem that cannot is fine."""
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
        except OSError:
            return
        try:
            _advise_dontneed(fd)
        finally:
            os.close(fd)

    def remove(self, path: Path) -> None:
        """Delete ``path`` (missing is fine)."""
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass

    def free_bytes(self, path: Path) -> int:
        """Free space for an unprivileged user on the filesystem holding ``path``."""
        return int(shutil.disk_usage(path).free)

    def fsync(self, fd: int) -> None:
        """Push the data of the open file ``fd`` to the device."""
        os.fsync(fd)


def _advise_dontneed(fd: int) -> None:
    """``posix_fadvise(fd, 0, 0, DONTNEED)`` where the OS has it (Linux: start the write-out of
    dirty pages, drop the clean ones); ignored where it fails or is missing."""
    advise = getattr(os, "posix_fadvise", None)
    if advise is not None:
        with contextlib.suppress(OSError):
            advise(fd, 0, 0, os.POSIX_FADV_DONTNEED)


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
        """fsync the file (called periodically and at close).

        The fsync runs on a duplicate of the file's descriptor, outside the lock: under heavy
        write-out it can take seconds, and holding the lock through it would stall every thread
        that appends a row (the 100 Hz base poller) for as long.
        """
        with self._lock:
            if self._f is None:
                return
            try:
                fd = os.dup(self._f.fileno())
            except OSError as err:
                log.warning("%s: fsync failed: %s", self.path, err)
                return
        try:
            self.fs.fsync(fd)
        except OSError as err:  # a failing fsync must not kill the recording
            log.warning("%s: fsync failed: %s", self.path, err)
        finally:
            os.close(fd)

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


def event_record(clock: Clock, kind: str, message: str, **extra: Any) -> dict[str, Any]:
    """One ``events.jsonl`` line: ``{"t_ns", "clock", "kind", "message", ...extra}``, stamped
    now on ``clock`` (whose name travels with the stamp)."""
    return {"t_ns": clock.now_ns(), "clock": clock.name, "kind": kind, "message": message,
            **extra}


#: the attribute of a :class:`logging.LogRecord` that makes it an event (see :func:`event`)
EVENT_ATTR = "youbotloc_event"


def event(kind: str, **extra: Any) -> dict[str, Any]:
    """``extra=`` for a logging call that is also an event of ``kind`` with fields ``extra``."""
    return {EVENT_ATTR: (kind, extra)}


class EventLogHandler(logging.Handler):
    """Writes every log record made with ``extra=event(kind, ...)`` as an :func:`event_record`
    (its message the record's formatted message) to a JSON-lines file; other records pass by.

    The file is appended to (a service's restarts add to one log) and flushed per line, so a
    killed run keeps every event before the kill (a torn last line is skipped by
    :func:`youbotloc.files.read_log`). A write that fails is counted (``failed``) and logged
    once, never raised into the code that logged.
    """

    def __init__(self, path: Path, clock: Clock, fs: FileSystem | None = None) -> None:
        super().__init__(logging.DEBUG)
        self.clock = clock
        if path.exists() and not path.is_file():  # a FIFO would block the run, a folder fail
            raise SessionError(f"{path}: not a regular file: cannot append the events there")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._app: JsonlAppender | None = JsonlAppender(fs or FileSystem(), path)
        except OSError as err:
            raise SessionError(f"{path}: cannot open the events file: {err}") from err
        self.written = 0
        self.failed = 0

    def note(self, kind: str, message: str, **extra: Any) -> None:
        """Write one event directly (no log line): a run's start and stop."""
        app = self._app
        if app is None:
            return
        try:
            app.write(event_record(self.clock, kind, message, **extra))
            self.written += 1
        except (YoubotlocError, OSError) as err:
            self.failed += 1
            if self.failed == 1:
                log.warning("cannot write an event to %s: %s", app.path, err)

    def emit(self, record: logging.LogRecord) -> None:
        tagged = getattr(record, EVENT_ATTR, None)  # a LogRecord's extras are attributes
        if tagged is None:
            return
        kind, extra = tagged
        self.note(kind, record.getMessage(), level=record.levelname.lower(), **extra)

    def close(self) -> None:
        if self._app is not None:
            self._app.close()
            self._app = None
        super().close()
