"""Small file helpers every layer uses: the atomic write, content hashing, the cache folder,
the one check of an input file (:func:`open_regular`: a regular file of bounded size, so a
FIFO, a device or a huge file is refused before a byte is read), the one check of an output
path before the work starts (:func:`check_output`), and the one reader of append-only logs
(:func:`read_log`: the torn-last-line rule).

Part of the core: imports nothing of the package but :mod:`youbotloc.errors`.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Generic, TypeVar

from youbotloc.errors import UsageError, YoubotlocError

#: the largest text input read whole into memory (a pose log, a file list, a manifest, a
#: labels table, a map header): far beyond any real one (a 10-hour TUM trajectory at 100 Hz is
#: 300 MB), and a bound on what a hostile file can make a reader allocate
MAX_TEXT_BYTES = 1 << 30
#: the bytes :func:`check_output` writes to prove a folder takes data (a full disk still
#: creates an empty file)
PROBE_BYTES = 4096


@contextlib.contextmanager
def atomic_path(path: str | Path, *, fsync: bool = True,
                mode: int | None = None) -> Iterator[Path]:
    """Write a whole file atomically: the one "temporary file, then rename" of the package.

    Yields a temporary path beside ``path`` for the block to write. It is in the same folder,
    so the rename is atomic, and hidden and ending in ``.tmp``, so a folder listing, a replay
    or an import never takes a crash's leftover for the real file (writers that pick the
    format by the suffix are told it: ``savefig(format=...)``, ``np.save`` to an open file).
    When the block ends without an exception the file gets ``mode`` (if given), is flushed to
    disk (``fsync``, unless told not to: the recorder's frames are synced on its own schedule)
    and renamed over ``path``. On any exception it is removed and ``path`` is untouched, so a
    reader never sees half a file and nothing half-written is left behind.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        yield tmp
        if mode is not None:
            os.chmod(tmp, mode)
        if fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def file_sha256(path: str | Path) -> str:
    """The SHA-256 (hex) of a file's bytes, read in 1 MiB chunks.

    A file's identity, whatever its name or mtime. Raises :class:`OSError` when the file
    cannot be read (a FIFO or a device is refused as ``EINVAL`` rather than read: it could
    block or never end); callers say what the file was (a model, a dataset image) in their own
    error.
    """
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(22, "not a regular file", str(path))
    with os.fdopen(fd, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def open_regular(path: str | Path, *, what: str = "file", max_bytes: int | None = MAX_TEXT_BYTES,
                 error: Callable[[str], Exception] = YoubotlocError,
                 follow_symlinks: bool = True) -> Iterator[BinaryIO]:
    """Open an input for reading, refusing anything but a regular file of at most
    ``max_bytes``: the one check every reader of a user's file makes.

    The file is opened with ``O_NONBLOCK``, so a FIFO named as an input cannot hang the
    command, and checked with ``fstat`` on the open descriptor (no race with a rename): a
    FIFO, a device (``/dev/zero`` never ends), a socket or a folder is refused before a byte
    is read, and so is a file larger than ``max_bytes`` (``None``: no bound, for files read in
    chunks). ``follow_symlinks=False`` refuses a symbolic link itself (key files).

    Raises:
        FileNotFoundError: the file does not exist (callers decide whether that is an error).
        YoubotlocError: ``error``: unreadable, not a regular file, or too large; one line
            naming the file and ``what`` it was.
    """
    p = Path(path)
    flags = os.O_RDONLY | os.O_NONBLOCK | (0 if follow_symlinks else os.O_NOFOLLOW)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise
    except OSError as err:
        raise error(f"{p}: cannot read the {what}: {err.strerror or err}") from err
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a folder" if stat.S_ISDIR(st.st_mode) else
                    "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file")
            raise error(f"{p}: cannot read the {what}: it is {kind}, not a regular file")
        if max_bytes is not None and st.st_size > max_bytes:
            raise error(f"{p}: the {what} is {st.st_size} bytes, more than the "
                        f"{max_bytes} such a file may have (refused)")
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as f:
        yield f


def read_regular(path: str | Path, *, what: str = "file",
                 max_bytes: int | None = MAX_TEXT_BYTES,
                 error: Callable[[str], Exception] = YoubotlocError,
                 follow_symlinks: bool = True) -> bytes:
    """The bytes of an input file, with the checks of :func:`open_regular` (a file that
    grows past ``max_bytes`` while it is read is refused too)."""
    with open_regular(path, what=what, max_bytes=max_bytes, error=error,
                      follow_symlinks=follow_symlinks) as f:
        try:
            data = f.read() if max_bytes is None else f.read(max_bytes + 1)
        except OSError as err:
            raise error(f"{path}: cannot read the {what}: {err.strerror or err}") from err
    if max_bytes is not None and len(data) > max_bytes:
        raise error(f"{path}: the {what} grew past {max_bytes} bytes while it was read "
                    "(refused)")
    return data


def read_text(path: str | Path, *, what: str = "file", max_bytes: int = MAX_TEXT_BYTES,
              error: Callable[[str], Exception] = YoubotlocError) -> str:
    """A UTF-8 text input (a byte-order mark at the start is dropped: spreadsheet programs
    write one), with the checks of :func:`open_regular`."""
    data = read_regular(path, what=what, max_bytes=max_bytes, error=error)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise error(f"{path}: the {what} is not UTF-8 text (byte {err.start})") from err


def check_output(path: str | Path, *, what: str = "the output", need_bytes: int = 0,
                 folder: bool = False, error: type[YoubotlocError] = UsageError) -> None:
    """Before the work starts: ``path`` can be written, and nothing is left behind by asking.

    The one check of an output path (a run summary, a report folder, a model, an ONNX file, a
    dataset folder, a map). The folder that will hold ``path`` exists or can be made, is a
    folder, takes a file of :data:`PROBE_BYTES` bytes (flushed to disk, so a full disk and a
    read-only one are both found) and has ``need_bytes`` free. Folders this check had to make
    are removed again, and so is the probe. ``folder=True``: ``path`` is a folder to be made
    (or replaced) beside its siblings; otherwise it is a file and an existing folder there is
    refused.

    Raises:
        YoubotlocError: ``error`` (default :class:`~youbotloc.errors.UsageError`), one line.
    """
    p = Path(path)
    if not folder and p.is_dir():
        raise error(f"{p}: is a folder; name a file for {what}")
    if folder and p.exists() and not p.is_dir():
        raise error(f"{p}: exists and is not a folder")
    parent = p.parent if str(p.parent) else Path(".")
    made: list[Path] = []
    probe = parent / f".{p.name}.{secrets.token_hex(4)}.probe.tmp"
    try:
        missing: list[Path] = []
        q = parent
        while not q.exists():
            missing.append(q)
            if q.parent == q:
                break
            q = q.parent
        for d in reversed(missing):
            d.mkdir()
            made.append(d)
        if not parent.is_dir():
            raise NotADirectoryError(20, "not a folder", str(parent))
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, b"\0" * PROBE_BYTES)
            os.fsync(fd)
        finally:
            os.close(fd)
        free = shutil.disk_usage(parent).free
    except OSError as err:
        raise error(f"{p}: cannot write {what} there ({err.strerror or err})") from err
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
        for d in reversed(made):
            with contextlib.suppress(OSError):
                d.rmdir()
    if free < need_bytes:
        raise error(f"{p}: only {free / 2**20:.0f} MB free, {what} needs about "
                    f"{need_bytes / 2**20:.0f} MB")


def cache_dir() -> Path:
    """youbotloc's cache folder: ``$YOUBOTLOC_CACHE`` when set, else
    ``$XDG_CACHE_HOME/youbotloc`` (the systemd unit sets ``/var/cache/youbotloc``), else
    ``~/.cache/youbotloc``. Frame caches, ONNX exports and TensorRT engines live under it."""
    env = os.environ.get("YOUBOTLOC_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "youbotloc"


T = TypeVar("T")


@dataclass(frozen=True)
class LogLines(Generic[T]):
    """What :func:`read_log` got from an append-only log.

    Attributes:
        items: what ``parse`` returned for each complete line (``None`` results left out).
        torn: 1 when the last line had no newline (a writer killed mid-line) and was dropped,
            else 0.
        path: the file read.
    """

    items: list[T]
    torn: int
    path: Path


def read_log(path: str | Path, parse: Callable[[int, str], T | None], *,
             error: type[YoubotlocError] = YoubotlocError) -> LogLines[T]:
    """Read an append-only log (CSV rows, JSON lines) with the one torn-last-line rule.

    Every writer of these logs appends whole lines ending in ``\\n`` and flushes each one, so a
    crash can only leave the *last* line without its newline. The rule:

    * a last line without its newline is torn: dropped unparsed and counted in ``torn``;
    * every other line is complete, and one that ``parse`` refuses (or that is not UTF-8) is
      corruption: ``error("<path>:<line>: <why>")``.

    Args:
        path: the log.
        parse: ``parse(line_number, text)`` for each complete line (1-based number, text without
            its newline; a ``\\r`` before it is kept). Return ``None`` to leave a line out
            (blank lines, a header). Raise :class:`ValueError` (``json.JSONDecodeError`` is one)
            or a :class:`YoubotlocError` for a malformed line.
        error: the error class raised for a malformed line or an unreadable file.

    Raises:
        FileNotFoundError: the file does not exist (callers decide whether that is an error).
        YoubotlocError: ``error``, as above.
    """
    p = Path(path)
    # the package's own logs: any size (a day of base samples passes 1 GiB), never a FIFO
    raw = read_regular(p, what="log", max_bytes=None, error=error)
    chunks = raw.split(b"\n")
    tail = chunks.pop()  # b"" when the file ends with its newline
    torn = 1 if tail else 0
    items: list[T] = []
    for n, chunk in enumerate(chunks, start=1):
        try:
            text = chunk.decode("utf-8")
            item = parse(n, text)
        except (ValueError, YoubotlocError) as err:
            raise error(f"{p}:{n}: {err}") from err
        if item is not None:
            items.append(item)
    return LogLines(items, torn, p)
