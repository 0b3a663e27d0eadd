"""The files a training run writes beside the model: where they go, the resume state (weights,
optimiser, epoch, RNG states, history) and the rescue of a checkpoint the disk refused."""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

from youbotloc.errors import ModelError, UsageError
from youbotloc.files import atomic_path, cache_dir
from youbotloc.files import check_output as check


def side_paths(out: Path) -> dict[str, Path]:
    """The files written beside the model file."""
    return {"last": out.with_name(out.name + ".last.pt"),
            "log": out.with_name(out.name + ".log.csv"),
            "curves": out.with_name(out.name + ".curves.png")}


def check_output(out: Path, need_bytes: int) -> None:
    """Before training: the model's folder exists or can be made, takes a file, and has room
    (:func:`youbotloc.files.check_output`).

    Raises:
        UsageError: the folder cannot be written or has less than ``need_bytes`` free.
    """
    check(out, what="the model", need_bytes=need_bytes)


def save_or_rescue(write: Callable[[Path], Any], path: Path) -> None:
    """Write ``path`` with ``write`` (an atomic write: a failure leaves no temporary file);
    on a failure keep the checkpoint in the cache folder instead and stop with one line saying
    where it is."""
    try:
        write(path)
        return
    except OSError as err:
        reason = err.strerror or str(err)
    rescue = cache_dir() / "rescued" / path.name
    try:
        rescue.parent.mkdir(parents=True, exist_ok=True)
        write(rescue)
    except OSError as err2:
        raise ModelError(f"{path}: cannot write ({reason}), and not to {rescue} either "
                         f"({err2.strerror or err2})") from err2
    raise ModelError(f"{path}: cannot write ({reason}); the checkpoint was kept at {rescue}")


def save_state(state: dict[str, Any], path: Path) -> None:
    import torch
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def rng_state() -> dict[str, Any]:
    import torch
    st: dict[str, Any] = {"torch": torch.get_rng_state(), "python": list(random.getstate()[1]),
                          "python_version": random.getstate()[0]}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict[str, Any]) -> None:
    import torch
    torch.set_rng_state(st["torch"])
    random.setstate((st["python_version"], tuple(st["python"]), None))
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def load_state(path: Path) -> dict[str, Any]:
    """The resume state written by :func:`save_state`.

    Raises:
        UsageError: there is none.
        ModelError: it cannot be read.
    """
    import torch
    if not path.is_file():
        raise UsageError(f"{path}: nothing to resume (no training state)")
    try:
        state: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several kinds for a damaged file
        raise ModelError(f"{path}: unreadable training state: {err}") from err
    return state
