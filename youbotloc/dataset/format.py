"""The dataset format: what ``youbotloc dataset build`` writes and training reads.

A dataset is a folder::

    DATASET/
      manifest.json      sources, label source, transforms, camera, image size, counts, hashes
      labels.csv         image,t_ns,x_m,y_m,yaw_deg,session,frame_seq,sha256   (the thesis's
                         table, and each frame file's SHA-256)
      images/            the frames (hard links to the session's files where possible)
      splits/random.json       {"kind": "random", "train": [rows], "val": [rows], "params": {...}}
      splits/time_block.json   {"kind": "time_block", ...}   (blocks of time with a gap)
      geometry.csv       optional, one row per label row: depth image, right eye, 6-DoF pose
      depth/             optional 16-bit depth PNGs (metres = value * manifest depth.scale_m)
      right/             optional right-eye frames (rectified, same size as images/)

Splits are three-way (version 2): ``train`` rows fit the network, ``select`` rows choose the
checkpoint and every tuned parameter, ``test`` rows are only ever scored. A version-1 split file
(``train``/``val``) reads as ``select`` = empty, ``test`` = ``val``.

``geometry.csv`` has the columns ``depth,right,pose``: paths relative to the dataset (empty when
absent) and ``pose``, the 12 numbers of ``T_map_cam`` (3x4, row-major, space-separated; camera
optical frame, x right, y down, z forward; map frame z up, metres) or empty when unknown. The
manifest's ``intrinsics`` (``fx, fy, cx, cy`` at the stored image size, pixels), ``depth``
(``{"dir", "scale_m"}``) and ``stereo`` (``{"dir", "baseline_m"}``) say what the files mean.

``t_ns`` is the frame's capture time on the host monotonic clock; ``x_m``/``y_m`` metres and
``yaw_deg`` degrees in (-180, 180] of the labelled pose (camera or base, as the manifest says).
Row indices in the splits refer to ``labels.csv`` rows (0-based, header excluded).

``sha256`` (version 3) is the SHA-256 of the frame file as stored under ``images/``: what the
row *is*, whatever the manifest says or when the dataset was made, so a map or a model can
name the frames it was built from and be refused on them (:meth:`Dataset.frame_hashes`; a
version 1 or 2 dataset, without the column, has them computed from its files when asked).
A frame that is a symbolic link is stored as its target (linked or copied), never as a link.

Over 600 lines, on purpose: the writer, the reader and the split files are one file format,
changed together and read together (the format's version is theirs).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shutil
import stat
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from youbotloc import __version__
from youbotloc.clock import utc_now_iso
from youbotloc.config.dataset import (  # the split grammar, named here too
    DEFAULT_BLOCK_PATTERN,
    ROLES,
    BlockPattern,
    SplitConfig,
    check_fractions,
    parse_block_pattern,
)
from youbotloc.errors import DatasetError
from youbotloc.files import atomic_path, check_output, file_sha256, read_regular
from youbotloc.geometry import is_rigid, wrap_deg

FORMAT = "youbotloc-dataset"
VERSION = 3
LABELS_FILE = "labels.csv"
MANIFEST_FILE = "manifest.json"
SPLITS_DIR = "splits"
IMAGES_DIR = "images"
SPLIT_KINDS = ("random", "time_block")
GEOMETRY_FILE = "geometry.csv"
GEOMETRY_COLUMNS = ("depth", "right", "pose")
DEPTH_DIR = "depth"
RIGHT_DIR = "right"
#: how many coefficients an OpenCV distortion vector may have
DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


class Split(NamedTuple):
    """Row indices of a three-way split (sorted, disjoint)."""

    train: np.ndarray
    select: np.ndarray
    test: np.ndarray

    @property
    def fit_rows(self) -> np.ndarray:
        """Rows that training and map building may use (train + select)."""
        return np.sort(np.concatenate([self.train, self.select]))


@dataclass(frozen=True)
class FrameGeometry:
    """What a frame carries beyond its planar label (any part may be missing)."""

    depth: str = ""                     # relative path of a 16-bit depth PNG, or ""
    right: str = ""                     # relative path of the right eye, or ""
    t_map_cam: np.ndarray | None = None  # 4x4 camera-to-map transform, or None


@dataclass(frozen=True)
class LabelRow:
    image: str  # relative to the dataset folder
    t_ns: int
    x_m: float
    y_m: float
    yaw_deg: float
    session: str
    frame_seq: int
    sha256: str = ""  # the stored frame file's; "" -> computed when the table is written


COLUMNS = tuple(f.name for f in fields(LabelRow))
#: the columns of a version 1 or 2 table (no frame hashes)
COLUMNS_V2 = COLUMNS[:-1]


class DatasetWriter:
    """Writes a dataset folder; refuses to write into a non-empty folder unless ``overwrite``."""

    def __init__(self, root: str | Path, *, overwrite: bool = False) -> None:
        self.root = Path(root)
        check_out(self.root, overwrite=overwrite)
        if self.root.exists() and any(self.root.iterdir()):
            _clear_dataset(self.root)
        (self.root / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
        (self.root / SPLITS_DIR).mkdir(exist_ok=True)
        self._rows: list[LabelRow] = []
        self._closed = False
        self.count = 0
        self._geometry: list[FrameGeometry | None] = []

    def add_image(self, src: str | Path, name: str, *, folder: str = IMAGES_DIR) -> str:
        """Place a file in ``folder`` (``images/``, ``depth/``, ``right/``): a hard link, else a
        byte copy, never a re-encode; returns its path relative to the dataset. A symbolic
        link is followed: its target is linked or copied (a link would dangle or point out of
        the dataset); a target that is not a regular file is refused."""
        rel = f"{folder}/{name}"
        dst = self.root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.exists() or dst.is_symlink():
            dst.unlink()
        target = os.path.realpath(src)
        try:
            st = os.stat(target)
        except OSError as err:
            raise DatasetError(f"{src}: cannot read: {err.strerror or err}") from err
        if not stat.S_ISREG(st.st_mode):
            raise DatasetError(f"{src}: not a regular file (refused)")
        try:
            os.link(target, dst)
        except OSError:
            shutil.copyfile(target, dst)
        return rel

    def add(self, row: LabelRow, geometry: FrameGeometry | None = None) -> int:
        """Append a label row (and what the frame carries besides); returns its row index.
        The table is written by :meth:`close`, when every frame file is in place (a row
        without ``sha256`` gets its stored frame's)."""
        vals = (row.x_m, row.y_m, row.yaw_deg)
        if not all(math.isfinite(float(v)) for v in vals):
            raise DatasetError(f"{row.image}: non-finite label {vals}")
        self._rows.append(row)
        self._geometry.append(geometry)
        self.count += 1
        return self.count - 1

    def _write_labels(self) -> None:
        with atomic_path(self.root / LABELS_FILE) as tmp, \
                open(tmp, "w", newline="", encoding="utf-8") as f:
            wr = csv.writer(f)
            wr.writerow(COLUMNS)
            for r in self._rows:
                try:
                    sha = r.sha256 or file_sha256(self.root / r.image)
                except OSError as err:
                    raise DatasetError(f"{self.root / r.image}: cannot read the stored frame: "
                                       f"{err.strerror or err}") from err
                wr.writerow([r.image, int(r.t_ns), f"{r.x_m:.6f}", f"{r.y_m:.6f}",
                             f"{wrap_deg(r.yaw_deg):.4f}", r.session, int(r.frame_seq), sha])

    def write_split(self, kind: str, split: Split, params: dict[str, Any] | None = None) -> None:
        """Write a three-way split; the roles must be disjoint and within the rows written."""
        doc: dict[str, Any] = {"kind": kind, "version": 2, "params": params or {}}
        seen: set[int] = set()
        for role, rows in zip(ROLES, split):
            ids = [int(i) for i in rows]
            if any(i < 0 or i >= self.count for i in ids):
                raise DatasetError(f"split {kind!r}: {role} rows out of range")
            if seen.intersection(ids):
                raise DatasetError(f"split {kind!r}: {role} rows overlap another role")
            seen.update(ids)
            doc[role] = sorted(ids)
        _write_json(self.root / SPLITS_DIR / f"{kind}.json", doc)

    def _write_geometry(self) -> None:
        if not any(g is not None for g in self._geometry):
            return
        with atomic_path(self.root / GEOMETRY_FILE) as tmp, \
                open(tmp, "w", newline="", encoding="utf-8") as f:
            wr = csv.writer(f)
            wr.writerow(GEOMETRY_COLUMNS)
            for g in self._geometry:
                g = g or FrameGeometry()
                pose = ""
                if g.t_map_cam is not None:
                    m = np.asarray(g.t_map_cam, np.float64)
                    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
                        raise DatasetError(f"{g}: pose must be a finite 4x4 matrix")
                    pose = " ".join(f"{v:.9g}" for v in m[:3].reshape(-1))
                wr.writerow([g.depth, g.right, pose])

    def write_manifest(self, manifest: dict[str, Any]) -> dict[str, Any]:
        """Write the tables (:meth:`close`) and then ``manifest.json``: the keys of
        ``manifest`` (what this dataset's maker knows: sources, camera, counts...) with those
        every dataset has, filled in here: ``format``, ``version``, ``created_utc``
        (:func:`youbotloc.clock.utc_now_iso`), ``software`` and ``labels_sha256`` (of
        ``labels.csv`` as written). The one manifest writer of build, import and the
        simulator's dataset. Returns the document written."""
        self.close()
        doc = {"created_utc": utc_now_iso(), "software": {"youbotloc": __version__},
               **manifest, "format": FORMAT, "version": VERSION,
               "labels_sha256": file_sha256(self.root / LABELS_FILE)}
        _write_json(self.root / MANIFEST_FILE, doc)
        return doc

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._write_labels()
            self._write_geometry()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()


def check_out(out: Path, *, overwrite: bool) -> None:
    """Before any work: refuse a non-empty ``out`` (unless ``overwrite`` and it holds a
    dataset), and a place where the dataset cannot be written
    (:func:`youbotloc.files.check_output`)."""
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise DatasetError(f"{out}: already exists and is not empty "
                               "(choose another --out or pass --overwrite)")
        if not (out / MANIFEST_FILE).is_file():
            raise DatasetError(f"{out}: not empty and not a youbotloc dataset; "
                               "refusing to overwrite it even with --overwrite")
    check_output(out, what="the dataset", folder=True, error=DatasetError)


@contextmanager
def staged_dataset(out: str | Path, *, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling folder to write a dataset into; on success it replaces ``out`` (the
    old dataset, with ``overwrite``, is removed only then), on any error it is removed, so a
    failed build or import leaves ``out`` as it was."""
    out = Path(out)
    check_out(out, overwrite=overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def empty_roles(kind: str, split: Split) -> list[str]:
    """Warnings for the roles of a split that got no frame (``[]`` when all have some)."""
    return [f"split {kind}: no {role} frames" for role, rows in zip(ROLES, split)
            if len(rows) == 0]


def _clear_dataset(root: Path) -> None:
    """Remove what a previous build wrote (only the dataset's own files), so no stale image or
    split survives an ``--overwrite``."""
    for name in (IMAGES_DIR, SPLITS_DIR, DEPTH_DIR, RIGHT_DIR):
        shutil.rmtree(root / name, ignore_errors=True)
    for name in (LABELS_FILE, MANIFEST_FILE, GEOMETRY_FILE, "trajectory.png"):
        (root / name).unlink(missing_ok=True)


def _write_json(path: Path, doc: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")


class Dataset:
    """A dataset folder opened for reading. ``labels`` holds one numpy array per column."""

    def __init__(self, root: Path, manifest: dict[str, Any], labels: dict[str, np.ndarray],
                 manifest_hash: str) -> None:
        self.root = root
        self.manifest = manifest
        self.labels = labels
        self.manifest_hash = manifest_hash

    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        root = Path(root)
        mpath = root / MANIFEST_FILE
        if not mpath.exists():
            raise DatasetError(f"{root}: not a youbotloc dataset (no {MANIFEST_FILE})")
        raw = read_regular(mpath, what="dataset manifest", error=DatasetError)
        try:
            manifest = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
            why = "nested too deep" if isinstance(err, RecursionError) else str(err)
            raise DatasetError(f"{mpath}: corrupt manifest: {why}") from err
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise DatasetError(f"{mpath}: not a youbotloc dataset manifest")
        if manifest.get("version", 0) > VERSION:
            raise DatasetError(f"{mpath}: dataset version {manifest.get('version')} is newer "
                               f"than this youbotloc reads ({VERSION}); upgrade youbotloc")
        labels = _read_labels(root / LABELS_FILE)
        ds = cls(root, manifest, labels, hashlib.sha256(raw).hexdigest())
        ds._geometry = _read_geometry(root / GEOMETRY_FILE, len(ds))
        return ds

    _geometry: list[FrameGeometry] | None = None

    def __len__(self) -> int:
        return len(self.labels["t_ns"])

    def image_path(self, i: int) -> Path:
        return self.root / str(self.labels["image"][i])

    def frame_hashes(self) -> np.ndarray:
        """The SHA-256 (hex) of every row's stored frame file, in row order: what each row
        *is*, the same for the same frame in any re-import or rebuild. From ``labels.csv``'s
        ``sha256`` column; a version 1 or 2 dataset (no column) has them computed from its
        image files on the first call.

        Raises:
            DatasetError: a frame file of an old dataset is missing or unreadable.
        """
        h = self.labels["sha256"]
        missing = np.flatnonzero(h == "")
        if missing.size:
            h = h.copy()
            for i in missing:
                try:
                    h[i] = file_sha256(self.image_path(int(i)))
                except OSError as err:
                    raise DatasetError(f"{self.image_path(int(i))}: cannot hash the frame "
                                       f"(row {int(i)}): {err.strerror or err}") from err
            self.labels["sha256"] = h
        return h

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the stored images."""
        img = self.manifest.get("image", {})
        return int(img.get("width", 0)), int(img.get("height", 0))

    @property
    def camera(self) -> dict[str, Any]:
        return dict(self.manifest.get("camera", {}))

    @property
    def intrinsics(self) -> tuple[float, float, float, float] | None:
        """``(fx, fy, cx, cy)`` in pixels at the stored image size, or None if unknown."""
        k = self.manifest.get("intrinsics")
        if not isinstance(k, dict):
            return None
        try:
            v = tuple(float(k[n]) for n in ("fx", "fy", "cx", "cy"))
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetError(f"{self.root}: manifest intrinsics unreadable: {err}") from err
        if not all(math.isfinite(x) for x in v) or v[0] <= 0 or v[1] <= 0:
            raise DatasetError(f"{self.root}: manifest intrinsics not positive and finite: {v}")
        return v  # type: ignore[return-value]

    @property
    def distortion(self) -> tuple[float, ...] | None:
        """The colour camera's lens distortion, OpenCV order (k1, k2, p1, p2[, k3[, k4, k5,
        k6[, s1..s4[, tx, ty]]]]), or None when the images are undistorted (or unknown)."""
        k = self.manifest.get("intrinsics")
        d = k.get("distortion") if isinstance(k, dict) else None
        if d is None:
            return None
        try:
            v = tuple(float(x) for x in d)
        except (TypeError, ValueError) as err:
            raise DatasetError(f"{self.root}: manifest intrinsics.distortion unreadable") from err
        if len(v) not in DISTORTION_LENGTHS or not all(math.isfinite(x) for x in v):
            raise DatasetError(f"{self.root}: manifest intrinsics.distortion: 4, 5, 8, 12 or 14 "
                               f"finite numbers, got {d!r}")
        return v if any(v) else None

    @property
    def t_color_depth(self) -> np.ndarray | None:
        """The depth camera's pose in the colour camera (4x4, metres) when the depth images
        are not registered to the colour frames, else None."""
        d = self.manifest.get("depth")
        t = d.get("t_color_depth") if isinstance(d, dict) else None
        if t is None:
            return None
        try:
            m = np.asarray(t, np.float64)
        except (TypeError, ValueError) as err:
            raise DatasetError(f"{self.root}: manifest depth.t_color_depth unreadable") from err
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or not is_rigid(m):
            raise DatasetError(f"{self.root}: manifest depth.t_color_depth is not a rigid 4x4 "
                               "transform")
        return m

    @property
    def depth_scale_m(self) -> float | None:
        """Metres per depth-PNG unit, or None when the dataset has no depth."""
        d = self.manifest.get("depth")
        if not isinstance(d, dict):
            return None
        scale = float(d.get("scale_m", 0.0))
        if not math.isfinite(scale) or scale <= 0:
            raise DatasetError(f"{self.root}: manifest depth.scale_m must be positive")
        return scale

    @property
    def stereo_baseline_m(self) -> float | None:
        """The stereo baseline in metres, or None when the dataset has no right eye."""
        st = self.manifest.get("stereo")
        if not isinstance(st, dict):
            return None
        b = float(st.get("baseline_m", 0.0))
        if not math.isfinite(b) or b <= 0:
            raise DatasetError(f"{self.root}: manifest stereo.baseline_m must be positive")
        return b

    def geometry(self, i: int) -> FrameGeometry:
        """Depth, right eye and 6-DoF pose of row ``i`` (empty when the dataset has none)."""
        if self._geometry is None:
            return FrameGeometry()
        return self._geometry[i]

    def split(self, kind: str = "time_block") -> Split:
        """The three-way split ``(train, select, test)`` stored under ``kind``."""
        if kind not in SPLIT_KINDS:
            raise DatasetError(f"unknown split {kind!r} (splits: {', '.join(SPLIT_KINDS)})")
        path = self.root / SPLITS_DIR / f"{kind}.json"
        try:
            doc = json.loads(read_regular(path, what="split file", error=DatasetError))
            if not isinstance(doc, dict):
                raise TypeError("not a JSON object")
            if "test" in doc:
                parts = [np.asarray(doc[r], dtype=np.int64) for r in ROLES]
            else:  # version 1: train / val
                parts = [np.asarray(doc["train"], dtype=np.int64), np.zeros(0, np.int64),
                         np.asarray(doc["val"], dtype=np.int64)]
        except FileNotFoundError as err:
            raise DatasetError(f"{path}: split {kind!r} missing from the dataset") from err
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, RecursionError) as err:
            raise DatasetError(f"{path}: corrupt split file: {err}") from err
        n = len(self)
        for name, idx in zip(ROLES, parts):
            if idx.ndim != 1:
                raise DatasetError(f"{path}: {name} rows must be a flat list")
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise DatasetError(f"{path}: {name} rows out of range for {n} labels")
        allrows = np.concatenate(parts)
        if np.unique(allrows).size != allrows.size:
            raise DatasetError(f"{path}: split roles overlap (a row in two roles)")
        return Split(*(np.sort(p) for p in parts))

    def split_params(self, kind: str = "time_block") -> dict[str, Any]:
        """The parameters a split was made with (recorded so a protocol can be reproduced)."""
        path = self.root / SPLITS_DIR / f"{kind}.json"
        try:
            doc = json.loads(read_regular(path, what="split file", error=DatasetError))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
            raise DatasetError(f"{path}: unreadable split file: {err}") from err
        params = doc.get("params", {}) if isinstance(doc, dict) else {}
        return dict(params) if isinstance(params, dict) else {}


def _csv_rows(path: Path, what: str) -> Iterator[list[str]]:
    """The records of one of the dataset's CSV tables, read with the input checks."""
    data = read_regular(path, what=what, error=DatasetError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text (byte {err.start})") from err
    return csv.reader(io.StringIO(text, newline=""))


def _read_geometry(path: Path, n: int) -> list[FrameGeometry] | None:
    if not path.exists():
        return None
    out: list[FrameGeometry] = []
    reader = _csv_rows(path, "geometry table")
    header = next(reader, None)
    if header is None or tuple(header) != GEOMETRY_COLUMNS:
        raise DatasetError(f"{path}: expected columns {','.join(GEOMETRY_COLUMNS)}, "
                           f"got {header}")
    for lineno, rec in enumerate(reader, start=2):
        if len(rec) != len(GEOMETRY_COLUMNS):
            raise DatasetError(f"{path}:{lineno}: expected {len(GEOMETRY_COLUMNS)} fields")
        depth, right, pose = rec
        for rel in (depth, right):
            if rel and (Path(rel).is_absolute() or ".." in Path(rel).parts):
                raise DatasetError(f"{path}:{lineno}: path {rel!r} leaves the dataset")
        t = None
        if pose.strip():
            try:
                v = np.array([float(x) for x in pose.split()], np.float64)
            except ValueError as err:
                raise DatasetError(f"{path}:{lineno}: pose: {err}") from err
            if v.size != 12 or not np.all(np.isfinite(v)):
                raise DatasetError(f"{path}:{lineno}: pose needs 12 finite numbers")
            t = np.eye(4)
            t[:3] = v.reshape(3, 4)
        out.append(FrameGeometry(depth, right, t))
    if len(out) != n:
        raise DatasetError(f"{path}: {len(out)} rows for {n} labels")
    return out


def _read_labels(path: Path) -> dict[str, np.ndarray]:
    cols: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    try:
        reader = _csv_rows(path, "labels table")
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: labels missing") from err
    header = next(reader, None)
    if header is None or tuple(header) not in (COLUMNS, COLUMNS_V2):
        raise DatasetError(f"{path}: expected columns {','.join(COLUMNS)}, got {header}")
    width = len(header)
    for lineno, rec in enumerate(reader, start=2):
        if len(rec) != width:
            raise DatasetError(f"{path}:{lineno}: expected {width} fields")
        try:
            cols["image"].append(rec[0])
            cols["t_ns"].append(int(rec[1]))
            cols["x_m"].append(float(rec[2]))
            cols["y_m"].append(float(rec[3]))
            cols["yaw_deg"].append(float(rec[4]))
            cols["session"].append(rec[5])
            cols["frame_seq"].append(int(rec[6]))
            sha = rec[7].strip().lower() if width > 7 else ""
        except ValueError as err:
            raise DatasetError(f"{path}:{lineno}: {err}") from err
        img = Path(rec[0])
        if not rec[0] or img.is_absolute() or ".." in img.parts:
            raise DatasetError(f"{path}:{lineno}: image {rec[0][:80]!r} leaves the dataset")
        if sha and (len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha)):
            raise DatasetError(f"{path}:{lineno}: sha256 {rec[7][:70]!r} is not a SHA-256")
        cols["sha256"].append(sha)
        if not -2**63 <= cols["t_ns"][-1] < 2**63 or not -2**63 <= cols["frame_seq"][-1] < 2**63:
            raise DatasetError(f"{path}:{lineno}: t_ns or frame_seq outside int64")
    return {
        "image": np.asarray(cols["image"], dtype=object),
        "t_ns": np.asarray(cols["t_ns"], dtype=np.int64),
        "x_m": np.asarray(cols["x_m"], dtype=np.float64),
        "y_m": np.asarray(cols["y_m"], dtype=np.float64),
        "yaw_deg": np.asarray(cols["yaw_deg"], dtype=np.float64),
        "session": np.asarray(cols["session"], dtype=object),
        "frame_seq": np.asarray(cols["frame_seq"], dtype=np.int64),
        "sha256": np.asarray(cols["sha256"], dtype=object),
    }


def time_block_split(t_ns: Sequence[int] | np.ndarray,
                     pattern: BlockPattern | str = DEFAULT_BLOCK_PATTERN) -> Split:
    """Honest split: the recording is cut by a repeating :class:`BlockPattern`, so train,
    select and test frames come from different stretches of time, with ``skip`` gaps between."""
    pat = parse_block_pattern(pattern) if isinstance(pattern, str) else pattern
    t = np.asarray(t_ns, dtype=np.int64)
    empty = np.zeros(0, np.int64)
    if t.size == 0:
        return Split(empty, empty, empty)
    if pat.unit == "s":
        pos = (t - t.min()) / 1e9
    else:
        rank = np.empty(t.size, np.float64)
        rank[np.argsort(t, kind="stable")] = np.arange(t.size)
        pos = rank
    phase = np.mod(pos + pat.offset, pat.period)
    edges = np.cumsum([length for _, length in pat.segments])
    seg = np.searchsorted(edges, phase, side="right")
    seg = np.minimum(seg, len(pat.segments) - 1)
    roles = np.array([r for r, _ in pat.segments], dtype=object)[seg]
    idx = np.arange(t.size)
    return Split(*(idx[roles == r] for r in ROLES))


def random_split(n: int, *, select_fraction: float = 0.1, test_fraction: float = 0.1,
                 seed: int = 0) -> Split:
    """The thesis's shuffled split (it had no select set; here 80/10/10 by default)."""
    check_fractions(select_fraction, test_fraction)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    n_test = max(1, int(round(n * test_fraction))) if n > 2 and test_fraction > 0 else 0
    n_sel = max(1, int(round(n * select_fraction))) if n > 2 and select_fraction > 0 else 0
    return Split(np.sort(perm[n_test + n_sel:]), np.sort(perm[n_test:n_test + n_sel]),
                 np.sort(perm[:n_test]))


def write_splits(w: DatasetWriter, t_ns: np.ndarray, split: SplitConfig) -> dict[str, Split]:
    """Write both splits of the rows written so far, each with the parameters it was made
    with: ``time_block`` cuts their capture times ``t_ns`` (one per row) by the pattern,
    ``random`` shuffles them. The one split step of build and import; returns the splits."""
    pattern = split.block_pattern()
    out = {"time_block": time_block_split(t_ns, pattern),
           "random": random_split(w.count, select_fraction=split.select_fraction,
                                  test_fraction=split.test_fraction, seed=split.seed)}
    w.write_split("time_block", out["time_block"], pattern.to_dict())
    w.write_split("random", out["random"], split.random_params())
    return out
