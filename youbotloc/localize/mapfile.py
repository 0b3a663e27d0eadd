"""The map file: a numpy ``.npz`` of plain arrays plus a JSON header, no pickles.

``meta`` is a uint8 array holding UTF-8 JSON: format name and version, what the map was built
from (dataset manifest hash, split kind, the exact rows and, when the builder gives them, the
SHA-256 of each row's frame), the config, intrinsics, image size, label frame, ``arrays`` (the
dtype and shape of every other member) and ``content_sha256``: the SHA-256 of every array
(name, dtype, shape and bytes, in name order) *and of the header itself* (its canonical JSON
without ``content_sha256``). Nothing in the file can change without the hash seeing it: a
header whose row list was emptied is refused like a changed array.

Loading trusts nothing before it is checked, in this order:

1. the path is a regular file no larger than half this machine's memory
   (:func:`youbotloc.files.read_regular`: a FIFO or a device is refused, never read);
2. its SHA-256 against the pin, when one is given;
3. the zip directory: only ``.npy`` members, stored (np.savez never compresses; a compressed
   member could inflate without bound), each no larger than the file;
4. the header member (a 1-D uint8 array), its JSON (a header nested past Python's recursion
   limit is refused), its version, and the sizes it declares: every array's npy header must
   declare exactly the dtype and shape the header lists, and those sizes must add up to what
   the zip directory says, *before* a byte of any array is read (a member declaring 10^11 x 3
   floats is refused in microseconds);
5. the arrays are read into buffers of the declared size, no object dtypes (no pickle), then
   the content hash over arrays and header;
6. the header's fields (intrinsics finite and positive, image size, label frame, rows, frame
   hashes) and the arrays' shapes against each other.

Every refusal is one line (:class:`~youbotloc.localize.errors.MapError`). The runtime pins the
file's own SHA-256 (``MapLocalizer.sha256``).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.files import atomic_path, read_regular
from youbotloc.localize.errors import MapError
from youbotloc.types import MAX_IMAGE_SIDE

FORMAT = "youbotloc-map"
#: 2: the header is under ``content_sha256`` and lists the arrays' dtypes and shapes
VERSION = 2
#: arrays every map has, with their dtype kinds and dimensions
ARRAYS = {
    "kf_rows": ("i", 1), "kf_t_map_cam": ("f", 3), "kf_label": ("f", 2), "kf_global": ("f", 2),
    "kf_start": ("i", 1), "kp": ("f", 2), "desc": ("uf", 2), "xyz": ("f", 2),
}
HEADER = "meta"
#: the most members a map file may have (the arrays above, the header, and room for more)
MAX_MEMBERS = 64
#: the longest header taken (the row list and a frame hash per row fit for ten million rows)
MAX_HEADER_BYTES = 1 << 30


def max_map_bytes() -> int:
    """The largest map file read: half this machine's physical memory (a map is held whole
    while it is checked; a larger one could only end in an out-of-memory kill)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")) // 2
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not Linux
        return 8 << 30


def _header_bytes(meta: dict[str, Any]) -> bytes:
    """The canonical JSON of the header as hashed: every field but ``content_sha256``."""
    doc = {k: v for k, v in meta.items() if k != "content_sha256"}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def content_hash(arrays: dict[str, np.ndarray], meta: dict[str, Any] | None = None) -> str:
    """The SHA-256 of the arrays (name, dtype, shape and bytes, in name order) and, when given,
    of the header (:func:`_header_bytes`)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    if meta is not None:
        h.update(b"header|")
        h.update(_header_bytes(meta))
    return h.hexdigest()


def save_map(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    """Write atomically (temporary file, then rename); returns the file's SHA-256."""
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    meta = dict(meta, format=FORMAT, version=VERSION,
                arrays={k: {"dtype": a.dtype.str, "shape": list(a.shape)}
                        for k, a in sorted(arrays.items())})
    meta.pop("content_sha256", None)
    try:
        meta["content_sha256"] = content_hash(arrays, meta)
    except ValueError as err:  # NaN or infinity in the header: not JSON
        raise MapError(f"{path}: the map header holds a non-finite number: {err}") from err
    buf = io.BytesIO()
    header = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), np.uint8)
    members: dict[str, Any] = {HEADER: header, **arrays}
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
        data = read_regular(path, what="map", max_bytes=max_map_bytes(), error=MapError)
    except FileNotFoundError as err:
        raise MapError(f"{path}: cannot read the map: no such file") from err
    sha = hashlib.sha256(data).hexdigest()
    if expect_sha256 is not None and sha != expect_sha256.lower():
        raise MapError(f"{path}: map sha256 {sha[:16]}... is not the pinned "
                       f"{expect_sha256[:16]}... (wrong or changed map file)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            members = _members(path, z, len(data))
            meta = _read_header(path, z, members[HEADER])
            specs = _declared(path, meta, members)
            arrays = {name: _read_array(path, z, members[name], dt, shape)
                      for name, (dt, shape) in specs.items()}
    except zipfile.BadZipFile as err:
        what = ("a plain .npy array, not a map archive" if data[:6] == b"\x93NUMPY"
                else f"corrupt or truncated: {err}")
        raise MapError(f"{path}: not a valid map file ({what})") from err
    except (OSError, EOFError, zipfile.LargeZipFile) as err:
        raise MapError(f"{path}: not a valid map file (corrupt or truncated): {err}") from err
    try:
        expected = content_hash(arrays, meta)
    except (ValueError, TypeError) as err:  # NaN or infinity in the header
        raise MapError(f"{path}: map header holds a non-finite number (not written by "
                       "youbotloc)") from err
    if meta.get("content_sha256") != expected:
        raise MapError(f"{path}: map content does not match its hash (changed or damaged)")
    _check_arrays(path, arrays)
    check_header(path, meta, arrays)
    return arrays, meta, sha


def _members(path: Path, z: zipfile.ZipFile, size: int) -> dict[str, zipfile.ZipInfo]:
    """The archive's members by array name, from its directory (nothing inflated yet)."""
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        raise MapError(f"{path}: not a youbotloc map ({len(infos)} members)")
    out: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        name = info.filename
        if not name.endswith(".npy") or "/" in name or name[:-4] in out:
            raise MapError(f"{path}: not a youbotloc map (member {name[:60]!r})")
        if info.compress_type != zipfile.ZIP_STORED or info.file_size != info.compress_size:
            raise MapError(f"{path}: map member {name!r} is compressed; youbotloc writes maps "
                           "uncompressed (a compressed member could inflate without bound)")
        if info.file_size > size:
            raise MapError(f"{path}: map member {name!r} declares {info.file_size} bytes, "
                           f"more than the {size}-byte file")
        out[name[:-4]] = info
    if HEADER not in out:
        raise MapError(f"{path}: not a youbotloc map (no header)")
    return out


def _npy_header(path: Path, f: Any, name: str) -> tuple[np.dtype[Any], tuple[int, ...], int]:
    """``(dtype, shape, header length)`` of one ``.npy`` member, from its first bytes."""
    try:
        major, minor = np.lib.format.read_magic(f)
        if (major, minor) == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif (major, minor) == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"npy format version {major}.{minor}")
    except (ValueError, TypeError, SyntaxError, OverflowError) as err:
        raise MapError(f"{path}: map member {name!r} is not a numpy array "
                       f"({str(err).splitlines()[0][:120]})") from err
    if fortran:
        raise MapError(f"{path}: map member {name!r} is in Fortran order (not written by "
                       "youbotloc)")
    if dtype.hasobject:
        raise MapError(f"{path}: not a valid map file: member {name!r} holds pickled objects "
                       "(refused)")
    return dtype, tuple(int(n) for n in shape), int(f.tell())


def _read_header(path: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo) -> dict[str, Any]:
    if info.file_size > MAX_HEADER_BYTES:
        raise MapError(f"{path}: map header of {info.file_size} bytes refused")
    with z.open(info) as f:
        dtype, shape, _ = _npy_header(path, f, HEADER)
        if dtype != np.uint8 or len(shape) != 1:
            raise MapError(f"{path}: not a youbotloc map (the header is {dtype} of shape "
                           f"{shape}, not UTF-8 bytes)")
        raw = f.read(shape[0] + 1)
    if len(raw) != shape[0]:
        raise MapError(f"{path}: map header is {len(raw)} bytes, its array declares {shape[0]}")
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MapError(f"{path}: corrupt map header: {err}") from err
    except RecursionError as err:
        raise MapError(f"{path}: corrupt map header: nested too deep") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise MapError(f"{path}: not a youbotloc map (format {meta.get('format')!r})"
                       if isinstance(meta, dict) else f"{path}: not a youbotloc map")
    version = meta.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise MapError(f"{path}: map version {version!r} unreadable")
    if version > VERSION:
        raise MapError(f"{path}: map version {version} is newer than this youbotloc reads "
                       f"({VERSION}); upgrade youbotloc or rebuild the map")
    if version < VERSION:
        raise MapError(f"{path}: map version {version} has an unchecked header (its row list "
                       "is not under the content hash); rebuild it with 'youbotloc map build'")
    return meta


def _declared(path: Path, meta: dict[str, Any], members: dict[str, zipfile.ZipInfo]
              ) -> dict[str, tuple[np.dtype[Any], tuple[int, ...]]]:
    """The dtype and shape of every array, as the header declares them, checked against the
    zip directory's sizes: the bound on what reading the arrays may allocate."""
    decl = meta.get("arrays")
    if not isinstance(decl, dict) or set(decl) != set(members) - {HEADER}:
        raise MapError(f"{path}: map header does not list the arrays the file holds")
    out: dict[str, tuple[np.dtype[Any], tuple[int, ...]]] = {}
    for name, spec in sorted(decl.items()):
        try:
            dtype = np.dtype(spec["dtype"])
            shape = tuple(spec["shape"])
            if dtype.hasobject or dtype.fields is not None or dtype.itemsize == 0:
                raise TypeError(f"dtype {dtype}")
            if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                       for n in shape) or len(shape) > 4:
                raise TypeError(f"shape {spec['shape']!r}")
        except (KeyError, TypeError, ValueError) as err:
            raise MapError(f"{path}: map header: array {name!r}: {err}") from err
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > members[name].file_size:
            raise MapError(f"{path}: map array {name!r} declares {shape} x {dtype} "
                           f"({nbytes} bytes) in a {members[name].file_size}-byte member")
        out[name] = (dtype, shape)
    return out


def _read_array(path: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo, dtype: np.dtype[Any],
                shape: tuple[int, ...]) -> np.ndarray:
    name = info.filename[:-4]
    with z.open(info) as f:
        got_dtype, got_shape, offset = _npy_header(path, f, name)
        if got_dtype != dtype or got_shape != shape:
            raise MapError(f"{path}: map array {name!r} is {got_shape} x {got_dtype}, the "
                           f"header says {shape} x {dtype}")
        arr = np.empty(shape, dtype)
        if offset + arr.nbytes != info.file_size:
            raise MapError(f"{path}: map member {name!r} has {info.file_size - offset} bytes "
                           f"of data for {arr.nbytes}")
        flat = arr.reshape(-1).view(np.uint8)
        got = 0
        while got < arr.nbytes:  # in 16 MiB pieces into the one buffer: no second copy
            chunk = f.read(min(1 << 24, arr.nbytes - got))
            if not chunk:
                raise MapError(f"{path}: map member {name!r} is truncated")
            flat[got:got + len(chunk)] = np.frombuffer(chunk, np.uint8)
            got += len(chunk)
        f.read(1)  # the end of the member: zipfile checks its CRC here
    return arr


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
    for name in ("kf_t_map_cam", "kf_label", "kf_global", "kp", "xyz", "desc"):
        if a[name].dtype.kind == "f" and not np.all(np.isfinite(a[name])):
            raise MapError(f"{path}: map array {name!r} holds non-finite numbers")
    from youbotloc.localize.features import THUMB
    width = 2 * THUMB[0] * THUMB[1]
    if a["kf_global"].shape[1] != width:
        raise MapError(f"{path}: map array 'kf_global' is {a['kf_global'].shape[1]} wide, "
                       f"the retrieval maps are {width}")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _hexes(v: Any) -> bool:
    return isinstance(v, list) and all(
        isinstance(h, str) and len(h) == 64 and all(c in "0123456789abcdef" for c in h)
        for h in v)


def check_header(path: Path | str, meta: dict[str, Any], arrays: dict[str, np.ndarray]
                 ) -> None:
    """The header's fields, each of the type and range the localizer takes, and consistent
    with the arrays; :class:`MapError` naming the first one that is not."""
    def bad(what: str) -> MapError:
        return MapError(f"{path}: map header: {what}")

    k = meta.get("intrinsics")
    if not isinstance(k, dict) or not all(_number(k.get(n)) for n in ("fx", "fy", "cx", "cy")):
        raise bad("intrinsics must be finite numbers fx, fy, cx, cy")
    if not (k["fx"] > 0 and k["fy"] > 0):
        raise bad(f"focal lengths must be positive, got fx {k['fx']}, fy {k['fy']}")
    size = meta.get("image_size")
    if not (isinstance(size, list) and len(size) == 2 and all(
            isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= MAX_IMAGE_SIDE
            for s in size)):
        raise bad(f"image_size must be [width, height] in pixels (1 to {MAX_IMAGE_SIDE}), "
                  f"got {str(size)[:60]}")
    frame = meta.get("label_frame", "camera")
    if frame not in ("camera", "base"):
        raise bad(f"label_frame {str(frame)[:40]!r} unknown (camera or base)")
    t_bc = meta.get("t_base_cam")
    if t_bc is not None or frame == "base":
        try:
            m = np.asarray(t_bc, np.float64)
        except (TypeError, ValueError) as err:
            raise bad("t_base_cam is not a 4x4 matrix") from err
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise bad("t_base_cam must be a finite 4x4 matrix"
                      + (" (a base-frame map needs the camera mount)" if t_bc is None else ""))
    rows = meta.get("rows")
    if not (isinstance(rows, list) and all(
            isinstance(r, int) and not isinstance(r, bool) and 0 <= r < 2**63 for r in rows)):
        raise bad("rows must be a list of dataset row numbers")
    if len(set(rows)) != len(rows):
        raise bad("rows holds a row twice")
    missing = set(arrays["kf_rows"].tolist()) - set(rows)
    if missing:
        raise bad(f"{len(missing)} keyframe rows are not among its rows (e.g. "
                  f"{min(missing)}): the row list does not say what the map was built from")
    hashes = meta.get("frame_sha256")
    if hashes is not None and not (_hexes(hashes) and len(hashes) == len(rows)):
        raise bad("frame_sha256 must hold one SHA-256 (64 hex digits) per row")
    for key in ("dataset", "config", "calibration"):
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            raise bad(f"{key} must be a mapping")
    if not isinstance(meta.get("features", "orb"), str):
        raise bad("features must be a name")
    if "split_kind" in meta and not isinstance(meta["split_kind"], (str, type(None))):
        raise bad("split_kind must be a name")
    if isinstance(meta.get("features"), str):
        from youbotloc.localize.features import Extractor
        try:
            params = (meta.get("config") or {}).get("feature_params")
            want = Extractor(meta["features"], 1, params=params if isinstance(params, dict)
                             else None).empty_descriptors()
        except MapError as err:
            raise bad(str(err)) from err
        d = arrays["desc"]
        if d.dtype != want.dtype or d.shape[1] != want.shape[1]:
            raise bad(f"{meta['features']} descriptors are {want.shape[1]} x {want.dtype}, the "
                      f"map's are {d.shape[1]} x {d.dtype}")
