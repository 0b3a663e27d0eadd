"""The dataset format: what ``youbotloc dataset build`` writes and training reads.

A dataset is a folder::

    DATASET/
      manifest.json      sources, label source, transforms, camera, image size, counts, hashes
      labels.csv         image,t_ns,x_m,y_m,yaw_deg,session,frame_seq   (the thesis's table)
      images/            the frames (hard links to the session's files where possible)
      splits/random.json       {"kind": "random", "train": [rows], "val": [rows], "params": {...}}
      splits/time_block.json   {"kind": "time_block", ...}   (blocks of time with a gap)

``t_ns`` is the frame's capture time on the host monotonic clock; ``x_m``/``y_m`` metres and
``yaw_deg`` degrees in (-180, 180] of the labelled pose (camera or base, as the manifest says).
Row indices in the splits refer to ``labels.csv`` rows (0-based, header excluded).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import astuple, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.errors import DatasetError

FORMAT = "youbotloc-dataset"
VERSION = 1
LABELS_FILE = "labels.csv"
MANIFEST_FILE = "manifest.json"
SPLITS_DIR = "splits"
IMAGES_DIR = "images"
SPLIT_KINDS = ("random", "time_block")


@dataclass(frozen=True)
class LabelRow:
    image: str  # relative to the dataset folder
    t_ns: int
    x_m: float
    y_m: float
    yaw_deg: float
    session: str
    frame_seq: int


COLUMNS = tuple(f.name for f in fields(LabelRow))


def wrap_deg(yaw_deg: float) -> float:
    """An angle in degrees folded into (-180, 180]."""
    y = math.fmod(yaw_deg, 360.0)
    if y <= -180.0:
        y += 360.0
    elif y > 180.0:
        y -= 360.0
    return y


class DatasetWriter:
    """Writes a dataset folder; refuses to write into a non-empty folder unless ``overwrite``."""

    def __init__(self, root: str | Path, *, overwrite: bool = False) -> None:
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            if not overwrite:
                raise DatasetError(f"{self.root}: already exists and is not empty "
                                   "(choose another --out or pass --overwrite)")
            if not (self.root / MANIFEST_FILE).is_file():
                raise DatasetError(f"{self.root}: not empty and not a youbotloc dataset; "
                                   "refusing to overwrite it even with --overwrite")
            _clear_dataset(self.root)
        (self.root / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
        (self.root / SPLITS_DIR).mkdir(exist_ok=True)
        self._f = open(self.root / LABELS_FILE, "w", newline="", encoding="utf-8")
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)
        self.count = 0

    def add_image(self, src: str | Path, name: str) -> str:
        """Place a frame in ``images/`` (hard link, else copy); returns its relative path."""
        rel = f"{IMAGES_DIR}/{name}"
        dst = self.root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.exists():
            dst.unlink()
        try:
            os.link(src, dst)
        except OSError:
            import shutil
            shutil.copyfile(src, dst)
        return rel

    def add(self, row: LabelRow) -> int:
        """Append a label row; returns its row index."""
        r = astuple(row)
        self._w.writerow([r[0], int(r[1]), f"{r[2]:.6f}", f"{r[3]:.6f}",
                          f"{wrap_deg(r[4]):.4f}", r[5], int(r[6])])
        self.count += 1
        return self.count - 1

    def write_split(self, kind: str, train: Iterable[int], val: Iterable[int],
                    params: dict[str, Any] | None = None) -> None:
        doc = {"kind": kind, "train": [int(i) for i in train], "val": [int(i) for i in val],
               "params": params or {}}
        _write_json(self.root / SPLITS_DIR / f"{kind}.json", doc)

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        doc = {"format": FORMAT, "version": VERSION, **manifest}
        _write_json(self.root / MANIFEST_FILE, doc)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _clear_dataset(root: Path) -> None:
    """Remove what a previous build wrote (only the dataset's own files), so no stale image or
    split survives an ``--overwrite``."""
    import shutil
    for name in (IMAGES_DIR, SPLITS_DIR):
        shutil.rmtree(root / name, ignore_errors=True)
    for name in (LABELS_FILE, MANIFEST_FILE, "trajectory.png"):
        (root / name).unlink(missing_ok=True)


def _write_json(path: Path, doc: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)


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
        if not mpath.is_file():
            raise DatasetError(f"{root}: not a youbotloc dataset (no {MANIFEST_FILE})")
        raw = mpath.read_bytes()
        try:
            manifest = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise DatasetError(f"{mpath}: corrupt manifest: {err}") from err
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise DatasetError(f"{mpath}: not a youbotloc dataset manifest")
        if manifest.get("version", 0) > VERSION:
            raise DatasetError(f"{mpath}: dataset version {manifest.get('version')} is newer "
                               f"than this youbotloc reads ({VERSION}); upgrade youbotloc")
        labels = _read_labels(root / LABELS_FILE)
        return cls(root, manifest, labels, hashlib.sha256(raw).hexdigest())

    def __len__(self) -> int:
        return len(self.labels["t_ns"])

    def image_path(self, i: int) -> Path:
        return self.root / str(self.labels["image"][i])

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the stored images."""
        img = self.manifest.get("image", {})
        return int(img.get("width", 0)), int(img.get("height", 0))

    @property
    def camera(self) -> dict[str, Any]:
        return dict(self.manifest.get("camera", {}))

    def split(self, kind: str = "time_block") -> tuple[np.ndarray, np.ndarray]:
        """(train rows, validation rows) of a stored split."""
        if kind not in SPLIT_KINDS:
            raise DatasetError(f"unknown split {kind!r} (splits: {', '.join(SPLIT_KINDS)})")
        path = self.root / SPLITS_DIR / f"{kind}.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            train = np.asarray(doc["train"], dtype=np.int64)
            val = np.asarray(doc["val"], dtype=np.int64)
        except FileNotFoundError as err:
            raise DatasetError(f"{path}: split {kind!r} missing from the dataset") from err
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise DatasetError(f"{path}: corrupt split file: {err}") from err
        n = len(self)
        for name, idx in (("train", train), ("val", val)):
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise DatasetError(f"{path}: {name} rows out of range for {n} labels")
        return train, val


def _read_labels(path: Path) -> dict[str, np.ndarray]:
    cols: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or tuple(header) != COLUMNS:
                raise DatasetError(f"{path}: expected columns {','.join(COLUMNS)}, got {header}")
            for lineno, rec in enumerate(reader, start=2):
                if len(rec) != len(COLUMNS):
                    raise DatasetError(f"{path}:{lineno}: expected {len(COLUMNS)} fields")
                try:
                    cols["image"].append(rec[0])
                    cols["t_ns"].append(int(rec[1]))
                    cols["x_m"].append(float(rec[2]))
                    cols["y_m"].append(float(rec[3]))
                    cols["yaw_deg"].append(float(rec[4]))
                    cols["session"].append(rec[5])
                    cols["frame_seq"].append(int(rec[6]))
                except ValueError as err:
                    raise DatasetError(f"{path}:{lineno}: {err}") from err
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: labels missing") from err
    return {
        "image": np.asarray(cols["image"], dtype=object),
        "t_ns": np.asarray(cols["t_ns"], dtype=np.int64),
        "x_m": np.asarray(cols["x_m"], dtype=np.float64),
        "y_m": np.asarray(cols["y_m"], dtype=np.float64),
        "yaw_deg": np.asarray(cols["yaw_deg"], dtype=np.float64),
        "session": np.asarray(cols["session"], dtype=object),
        "frame_seq": np.asarray(cols["frame_seq"], dtype=np.int64),
    }


def time_block_split(t_ns: Sequence[int] | np.ndarray, *, block_s: float = 20.0,
                     val_every: int = 5, gap_s: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Honest split: time is cut into blocks of ``block_s``; every ``val_every``-th block is
    validation; frames within ``gap_s`` of a train/validation boundary are dropped from both."""
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rel = (t - t.min()) / 1e9
    block = np.floor(rel / block_s).astype(np.int64)
    is_val = (block % val_every) == (val_every // 2)
    pos = rel - block * block_s
    # distance to the nearest block edge where the role changes
    prev_val = ((block - 1) % val_every) == (val_every // 2)
    next_val = ((block + 1) % val_every) == (val_every // 2)
    near_prev = (pos < gap_s) & (prev_val != is_val)
    near_next = ((block_s - pos) < gap_s) & (next_val != is_val)
    keep = ~(near_prev | near_next)
    idx = np.arange(t.size)
    return idx[keep & ~is_val], idx[keep & is_val]


def random_split(n: int, *, val_fraction: float = 0.1, seed: int = 0) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """The thesis's split: shuffled, 90 % train / 10 % validation."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    n_val = max(1, int(round(n * val_fraction))) if n > 1 else 0
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])
