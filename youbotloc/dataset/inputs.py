"""The inputs of ``dataset import`` (:mod:`.importer`): the parsers of its options
(intrinsics, distortion, a rigid transform, the up direction) and the readers of its files
(4x4 matrices, TUM file lists, times in file names, image folders), and the association of two
time series (TUM's ``associate.py``). Each refuses a malformed input with one line."""

from __future__ import annotations

import glob
import logging
import math
import re
from pathlib import Path

import numpy as np

from youbotloc.dataset import format as dfmt
from youbotloc.dataset.labels import check_ns, seconds_to_ns, tum_lines
from youbotloc.errors import DatasetError, ImageError, UsageError
from youbotloc.files import read_text
from youbotloc.geometry import is_rigid
from youbotloc.images import probe_image

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


# -- option parsing ----------------------------------------------------------------------
def _numbers(text: str, what: str) -> list[float]:
    try:
        v = [float(p) for p in re.split(r"[\s,;]+", text.strip()) if p]
    except ValueError as err:
        raise UsageError(f"{what}: not numbers: {text.strip()[:60]!r}") from err
    if not all(math.isfinite(x) for x in v):
        raise UsageError(f"{what}: numbers must be finite")
    return v


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``fx fy cx cy`` (pixels) from ``"fx fy cx cy"`` or a text file with a 3x3 ``K``."""
    p = Path(text)
    if p.is_file():
        raw = read_text(p, what="--intrinsics file", error=UsageError)
        v = _numbers(re.sub(r"#.*", "", raw), f"--intrinsics {p}")
        if len(v) != 9:
            raise UsageError(f"--intrinsics {p}: expected a 3x3 matrix (9 numbers), "
                             f"got {len(v)}")
        k = np.asarray(v).reshape(3, 3)
        if abs(k[0, 1]) > 1e-9 or np.any(np.abs(k[2] - (0, 0, 1)) > 1e-9) or k[1, 0] != 0:
            raise UsageError(f"--intrinsics {p}: not a pinhole K "
                             "([[fx 0 cx] [0 fy cy] [0 0 1]])")
        fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    else:
        v = _numbers(text, "--intrinsics")
        if len(v) != 4:
            raise UsageError(f"--intrinsics {text!r}: expected \"fx fy cx cy\" or a file "
                             "with a 3x3 matrix")
        fx, fy, cx, cy = v
    if fx <= 0 or fy <= 0:
        raise UsageError(f"--intrinsics: focal lengths must be positive, got {fx}, {fy}")
    return fx, fy, cx, cy


def parse_distortion(text: str) -> tuple[float, ...]:
    """Lens distortion coefficients in OpenCV's order (``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3
    s4 [tx ty]]]]``: 4, 5, 8, 12 or 14 numbers), inline or in a text file."""
    p = Path(text)
    what = f"--distortion {p}" if p.is_file() else "--distortion"
    if p.is_file():
        text = read_text(p, what="--distortion file", error=UsageError)
    v = _numbers(re.sub(r"#.*", "", text), what)
    if len(v) not in dfmt.DISTORTION_LENGTHS:
        raise UsageError(f"{what}: expected 4, 5, 8, 12 or 14 coefficients (OpenCV order k1 k2 "
                         f"p1 p2 k3 ...), got {len(v)}")
    if any(abs(x) > 1e3 for x in v):
        raise UsageError(f"{what}: coefficients over 1000 in magnitude are not a lens")
    return tuple(v)


def parse_transform(text: str, what: str) -> np.ndarray:
    """A rigid 4x4 transform: a text file (4x4 or 3x4) or 12 / 16 numbers inline."""
    p = Path(text)
    if p.is_file():
        try:
            t = read_matrix(p)
        except DatasetError as err:
            raise UsageError(f"{what}: {err}") from err
    else:
        v = _numbers(text, what)
        if len(v) not in (12, 16):
            raise UsageError(f"{what}: expected a file or 12 / 16 numbers (row-major 3x4 or "
                             f"4x4), got {len(v)}")
        t = np.eye(4)
        t[: len(v) // 4] = np.asarray(v).reshape(-1, 4)
    if not is_rigid(t):
        raise UsageError(f"{what}: not a rigid transform (orthonormal rotation, last row "
                         "0 0 0 1)")
    if np.abs(t[:3, 3]).max() > 10.0:
        raise UsageError(f"{what}: a translation over 10 m is not a sensor mount")
    return t


def parse_up(text: str) -> np.ndarray:
    """An "up" direction: an axis (``z``, ``-y``, ``+x``) or three numbers."""
    t = text.strip().lower()
    m = re.fullmatch(r"([+-]?)([xyz])", t)
    if m:
        return np.asarray(_AXES[m.group(2)]) * (-1.0 if m.group(1) == "-" else 1.0)
    v = _numbers(t, "--up")
    if len(v) != 3 or math.hypot(*v) < 1e-9:
        raise UsageError(f"--up {text!r}: expected an axis (x, -y, z, ...) or three numbers "
                         "of a non-zero vector")
    return np.asarray(v) / math.hypot(*v)


def parse_gravity(text: str) -> np.ndarray:
    """The gravity direction (points down) as three numbers: up is its opposite."""
    v = _numbers(text, "--gravity")
    if len(v) != 3 or math.hypot(*v) < 1e-9:
        raise UsageError(f"--gravity {text!r}: expected three numbers of a non-zero vector")
    return -np.asarray(v) / math.hypot(*v)


# -- readers -----------------------------------------------------------------------------
def read_matrix(path: Path) -> np.ndarray:
    """A 4x4 (or 3x4) transform from a text file; :class:`DatasetError` when malformed."""
    try:
        raw = read_text(path, what="matrix file", max_bytes=1 << 16, error=DatasetError)
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: missing matrix file") from err
    try:
        v = [float(p) for p in re.split(r"[\s,;]+", re.sub(r"#.*", "", raw).strip()) if p]
    except ValueError as err:
        raise DatasetError(f"{path}: not a matrix: {err}") from err
    if len(v) not in (12, 16):
        raise DatasetError(f"{path}: expected a 4x4 matrix (16 numbers) or 3x4 (12), "
                           f"got {len(v)}")
    t = np.eye(4)
    t[: len(v) // 4] = np.asarray(v).reshape(-1, 4)
    if len(v) == 16 and np.any(np.abs(t[3] - (0, 0, 0, 1)) > 1e-9):
        raise DatasetError(f"{path}: last row of a rigid transform must be 0 0 0 1")
    return t


def read_file_list(path: Path) -> list[tuple[int, str]]:
    """A TUM file list (``rgb.txt``, ``depth.txt``): ``timestamp filename`` lines."""
    out: list[tuple[int, str]] = []
    for lineno, parts in tum_lines(path):
        if len(parts) < 2:
            raise DatasetError(f"{path}:{lineno}: expected 'timestamp filename'")
        try:
            t = seconds_to_ns(parts[0])
        except ValueError as err:
            raise DatasetError(f"{path}:{lineno}: {err}") from err
        rel = parts[1]
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise DatasetError(f"{path}:{lineno}: file {rel!r} leaves the sequence folder")
        out.append((t, rel))
    return out


def stem_time_ns(stem: str) -> int | None:
    """A frame time from a file stem: seconds (``1305031102.175304``), or integer ns when it
    has more than 13 digits; ``None`` when the stem is not a number.

    Raises:
        ValueError: a number past the int64 nanosecond range (year 2262).
    """
    if re.fullmatch(r"\d{14,}", stem):
        return check_ns(int(stem), stem)
    if re.fullmatch(r"\d+(\.\d+)?", stem):
        return seconds_to_ns(stem)
    return None


def associate(ta: np.ndarray, tb: np.ndarray, max_dt_ns: int, *,
              one_to_one: bool = True) -> np.ndarray:
    """For each time in ``ta`` the index of its partner in ``tb`` (``-1``: none) within
    ``max_dt_ns``. ``one_to_one``: pairs taken greedily by smallest difference, each ``tb``
    used once (TUM's ``associate.py``); otherwise each ``ta`` takes its nearest ``tb`` (a
    sparse pose log may serve several frames)."""
    ta = np.asarray(ta, np.int64)
    tb = np.asarray(tb, np.int64)
    out = np.full(ta.size, -1, np.int64)
    if ta.size == 0 or tb.size == 0:
        return out
    order = np.argsort(tb, kind="stable")
    tbs = tb[order]
    if not one_to_one:
        k = np.searchsorted(tbs, ta)
        lo, hi = np.clip(k - 1, 0, tbs.size - 1), np.clip(k, 0, tbs.size - 1)
        j = np.where(np.abs(tbs[lo] - ta) <= np.abs(tbs[hi] - ta), lo, hi)
        ok = np.abs(tbs[j] - ta) <= max_dt_ns
        out[ok] = order[j[ok]]
        return out
    lo = np.searchsorted(tbs, ta - max_dt_ns, side="left")
    hi = np.searchsorted(tbs, ta + max_dt_ns, side="right")
    ia_l: list[np.ndarray] = []
    jb_l: list[np.ndarray] = []
    for i in np.flatnonzero(hi > lo):
        j = np.arange(lo[i], hi[i])
        ia_l.append(np.full(j.size, i))
        jb_l.append(j)
    if not ia_l:
        return out
    ia, jb = np.concatenate(ia_l), np.concatenate(jb_l)
    d = np.abs(ta[ia] - tbs[jb])
    used_a = np.zeros(ta.size, bool)
    used_b = np.zeros(tb.size, bool)
    for k in np.lexsort((jb, ia, d)):
        a, b = ia[k], jb[k]
        if not used_a[a] and not used_b[b]:
            used_a[a] = used_b[b] = True
            out[a] = order[b]
    return out


def list_images(src: str | Path, pattern: str | None = None) -> list[Path]:
    """Image files of a folder (filtered by ``pattern``, a glob on the name) or of a glob."""
    s = str(src)
    p = Path(s)
    if p.is_dir():
        cands = sorted(q for q in p.iterdir() if q.is_file())
        if pattern:
            cands = [q for q in cands if q.match(pattern)]
        else:
            cands = [q for q in cands if q.suffix.lower() in IMAGE_SUFFIXES]
    elif glob.has_magic(s):
        cands = sorted(Path(q) for q in glob.glob(s) if Path(q).is_file())
        if pattern:
            cands = [q for q in cands if q.match(pattern)]
    else:
        raise UsageError(f"{s}: no such image folder (and not a glob)")
    if not cands:
        raise DatasetError(f"{s}: no image matches"
                           + (f" --pattern {pattern!r}" if pattern else ""))
    return cands


def frame_times(files: list[Path], fps: float | None, what: str) -> np.ndarray:
    if fps is not None:
        if len(files) / fps * 1e9 >= 2**63:
            raise UsageError(f"--fps {fps:g}: {len(files)} frames would run past the int64 "
                             "nanosecond range")
        return (np.arange(len(files)) * (1e9 / fps)).round().astype(np.int64)
    t: list[int | None] = []
    for f in files:
        try:
            t.append(stem_time_ns(f.stem))
        except ValueError as err:
            raise DatasetError(f"{what} {f.name}: {err}") from err
    bad = next((f for f, v in zip(files, t) if v is None), None)
    if bad is not None:
        raise UsageError(f"{what} {bad.name}: no time in the file name (a number of seconds, "
                         "or ns); pass --fps to time frames by their order")
    return np.asarray(t, np.int64)


def image_kind(path: Path) -> tuple[str, tuple[int, int]]:
    """``(reason, (width, height))`` of a colour frame from its header
    (:func:`youbotloc.images.probe_image`); reason ``""`` when it is usable."""
    try:
        hdr = probe_image(path)
    except ImageError as err:
        log.debug("%s", err)
        return err.reason, (0, 0)
    if hdr.bit_depth != 8:
        return "image_16bit", (0, 0)
    return "", hdr.size


def common_size(sizes: list[tuple[int, int]]) -> tuple[int, int] | None:
    """The size most frames have (the dataset's); :class:`DatasetError` when none has more
    than half of them: a folder of mixed sizes is not one camera's sequence."""
    if not sizes:
        return None
    counts: dict[tuple[int, int], int] = {}
    for wh in sizes:
        counts[wh] = counts.get(wh, 0) + 1
    size, n = max(counts.items(), key=lambda kv: kv[1])
    if 2 * n <= len(sizes):
        listed = ", ".join(f"{w}x{h} ({k})" for (w, h), k in
                           sorted(counts.items(), key=lambda kv: -kv[1])[:5])
        raise DatasetError(f"the frames come in {len(counts)} sizes ({listed}) and none has "
                           f"most of the {len(sizes)} readable frames: import the frames of "
                           "one camera and size at a time (--pattern)")
    return size


def depth_problem(path: Path, size: tuple[int, int]) -> str:
    try:
        hdr = probe_image(path)
    except ImageError:
        return "depth_unreadable"
    if hdr.format != "png" or hdr.bit_depth != 16 or hdr.channels != 1:
        return "depth_not_16bit"
    if hdr.size != size:
        return "depth_size_mismatch"
    return ""
