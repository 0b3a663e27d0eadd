"""Small file helpers every layer uses: content hashing, the cache folder, and the one reader of
append-only logs (:func:`read_log`: the torn-last-line rule).

Part of the core: imports nothing of the package but :mod:`youbotloc.errors`.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

from youbotloc.errors import YoubotlocError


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
    cannot be read; callers say what the file was (a model, a dataset image) in their own error.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as err:
        raise error(f"{p}: cannot read: {err.strerror or err}") from err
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
