"""Small file helpers every layer uses: content hashing and the cache folder.

Part of the core: imports nothing of the package.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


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
