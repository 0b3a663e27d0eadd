"""The map file: a numpy ``.npz`` of plain arrays plus a JSON header, no pickles.

``meta`` is a uint8 array holding UTF-8 JSON: format name and version, what the map was built
from (dataset manifest hash, split kind, the exact rows), the config, intrinsics, image size,
label frame, and ``content_sha256``: the SHA-256 of every other array (name, dtype, shape and
bytes, in name order). Loading uses ``allow_pickle=False``, so an object array (a pickle) is
refused, and checks the content hash, so changed bytes or a truncated file are refused too.
The runtime pins the file's own SHA-256 (``MapLocalizer.sha256``).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.files import atomic_path
from youbotloc.localize.errors import MapError

FORMAT = "youbotloc-map"
VERSION = 1
#: arrays every map has, with their dtype kinds and dimensions
ARRAYS = {
    "kf_rows": ("i", 1), "kf_t_map_cam": ("f", 3), "kf_label": ("f", 2), "kf_global": ("f", 2),
    "kf_start": ("i", 1), "kp": ("f", 2), "desc": ("uf", 2), "xyz": ("f", 2),
}


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_map(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    """Write atomically (temporary file, then rename); returns the file's SHA-256."""
    meta = dict(meta, format=FORMAT, version=VERSION, content_sha256=content_hash(arrays))
    buf = io.BytesIO()
    header = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), np.uint8)
    members: dict[str, Any] = {"meta": header, **arrays}
    np.savez(buf, allow_pickle=False, **members)
    data = buf.getvalue()
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def load_map(path: str | Path, expect_sha256: str | None = None
             ) -> tuple[dict[str, np.ndarray], dict[str, Any], str]:
    """``(arrays, meta, file sha256)``; :class:`MapError` with one line for anything wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MapError(f"{path}: cannot read the map: {err.strerror or err}") from err
    sha = hashlib.sha256(data).hexdigest()
    if expect_sha256 is not None and sha != expect_sha256.lower():
        raise MapError(f"{path}: map sha256 {sha[:16]}... is not the pinned "
                       f"{expect_sha256[:16]}... (wrong or changed map file)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except ValueError as err:
        msg = "holds pickled objects (refused)" if "pickle" in str(err) else str(err)
        raise MapError(f"{path}: not a valid map file: {msg}") from err
    except (OSError, zipfile.BadZipFile, EOFError, KeyError) as err:
        raise MapError(f"{path}: not a valid map file (corrupt or truncated): {err}") from err
    header = arrays.pop("meta", None)
    if header is None or header.dtype != np.uint8 or header.ndim != 1:
        raise MapError(f"{path}: not a youbotloc map (no header)")
    try:
        meta = json.loads(header.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MapError(f"{path}: corrupt map header: {err}") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise MapError(f"{path}: not a youbotloc map (format {meta.get('format')!r})"
                       if isinstance(meta, dict) else f"{path}: not a youbotloc map")
    version = meta.get("version")
    if not isinstance(version, int) or version < 1:
        raise MapError(f"{path}: map version {version!r} unreadable")
    if version > VERSION:
        raise MapError(f"{path}: map version {version} is newer than this youbotloc reads "
                       f"({VERSION}); upgrade youbotloc or rebuild the map")
    if meta.get("content_sha256") != content_hash(arrays):
        raise MapError(f"{path}: map content does not match its hash (changed or damaged)")
    _check_arrays(path, arrays)
    return arrays, meta, sha


def _check_arrays(path: Path, a: dict[str, np.ndarray]) -> None:
    for name, (kinds, ndim) in ARRAYS.items():
        if name not in a:
            raise MapError(f"{path}: map lacks the array {name!r}")
        if a[name].dtype.kind not in kinds or a[name].ndim != ndim:
            raise MapError(f"{path}: map array {name!r} has dtype {a[name].dtype} and "
                           f"{a[name].ndim} dimensions")
    k = len(a["kf_rows"])
    n = len(a["kp"])
    start = a["kf_start"]
    if (a["kf_t_map_cam"].shape != (k, 4, 4) or a["kf_label"].shape != (k, 3)
            or len(a["kf_global"]) != k or start.shape != (k + 1,)):
        raise MapError(f"{path}: map keyframe arrays disagree in length")
    if len(a["desc"]) != n or a["xyz"].shape != (n, 3) or a["kp"].shape != (n, 2):
        raise MapError(f"{path}: map feature arrays disagree in length")
    if k == 0 or start[0] != 0 or start[-1] != n or np.any(np.diff(start) < 0):
        raise MapError(f"{path}: map keyframe index is inconsistent (or the map is empty)")
    for name in ("kf_t_map_cam", "kf_label", "kf_global", "kp", "xyz"):
        if not np.all(np.isfinite(a[name])):
            raise MapError(f"{path}: map array {name!r} holds non-finite numbers")
