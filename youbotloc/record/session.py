"""The session folder: what ``youbotloc record`` (and ``bag import``) writes, and its reader.

A session is a folder::

    SESSION/
      session.json     metadata: config, versions, devices, camera mode and calibration, arm pose,
                       camera mount, start/end times, counts, state (written at start, rewritten
                       atomically at the end)
      RECORDING        marker: present while recording; still there => the recorder was killed
      frames/000000.jpg ...          the camera frames (JPEG or PNG; a replayed JPEG/PNG file is
                       stored as it is, so one session may hold both)
      right/000000.jpg ...           optional: the right eye of a stereo camera, same file name
                       and encoding as the left frame; session.json "camera" then has
                       "stereo": {"baseline_m"} and "intrinsics": {fx, fy, cx, cy, width, height}
                       of the recorded (rectified) left eye
      frames.csv       file,t_ns,clock,seq,stamp_source,dropped_before,cam_new,cam_duplicate,
                       cam_dropped,rec_dropped,width,height
      base.csv         t_ns,clock,t_local_ns,t_read_ns, ticks/angle/velocity/error per wheel
                       (LF,RF,LB,RB), x,y,yaw,vx,vy,wz (odometry)
      joints.csv       t_ns,clock,t_local_ns,q1..q5,v1..v5,calibrated
      ground_truth.csv t_ns,clock,x,y,yaw        (simulation or an imported label topic)
      clock.jsonl      every clock-offset measurement (``youbotloc.timesync.write_measurement``)
      events.jsonl     {"t_ns", "clock", "kind", "message", ...}: gaps, reconnects, errors, stops

Times: ``t_ns`` is the sample's own stamp on the clock named in ``clock`` (``host_mono`` for
local devices, ``remote`` for the youBot PC); ``t_local_ns`` is that stamp corrected to
``host_mono`` with the clock model known at the time (``-1`` when none was known yet;
``dataset build`` refits the model from ``clock.jsonl`` anyway); ``t_read_ns`` the host time
the recorder received the sample. Frame ``t_ns`` is always the capture time on ``host_mono``.

Every file is append-only and flushed per row: after a crash the reader drops a torn last line
and frames whose file is missing, and :attr:`Session.finished` is false.
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from youbotloc.config.timesync import TimesyncConfig
from youbotloc.errors import SessionError
from youbotloc.files import read_log, read_regular
from youbotloc.record.clocksync import fit_clock_model, read_measurements
from youbotloc.types import WHEEL_ORDER

log = logging.getLogger(__name__)

FORMAT = "youbotloc-session"
VERSION = 1
META_FILE = "session.json"
MARKER_FILE = "RECORDING"
FRAMES_DIR = "frames"
RIGHT_DIR = "right"
FRAMES_FILE = "frames.csv"
BASE_FILE = "base.csv"
JOINTS_FILE = "joints.csv"
GROUND_TRUTH_FILE = "ground_truth.csv"
CLOCK_FILE = "clock.jsonl"
EVENTS_FILE = "events.jsonl"

FRAME_COLUMNS = ("file", "t_ns", "clock", "seq", "stamp_source", "dropped_before", "cam_new",
                 "cam_duplicate", "cam_dropped", "rec_dropped", "width", "height")
_W = [w.lower() for w in WHEEL_ORDER]
BASE_COLUMNS = (("t_ns", "clock", "t_local_ns", "t_read_ns")
                + tuple(f"ticks_{w}" for w in _W) + tuple(f"angle_{w}" for w in _W)
                + tuple(f"vel_{w}" for w in _W) + tuple(f"err_{w}" for w in _W)
                + ("x", "y", "yaw", "vx", "vy", "wz"))
JOINT_COLUMNS = (("t_ns", "clock", "t_local_ns")
                 + tuple(f"q{i}" for i in range(1, 6)) + tuple(f"v{i}" for i in range(1, 6))
                 + ("calibrated",))
GROUND_TRUTH_COLUMNS = ("t_ns", "clock", "x", "y", "yaw")

_STR_COLUMNS = {"file", "clock", "stamp_source"}
_INT_SUFFIXES = ("_ns",)
_INT_COLUMNS = {"seq", "dropped_before", "cam_new", "cam_duplicate", "cam_dropped",
                "rec_dropped", "width", "height", "calibrated"} | {f"ticks_{w}" for w in _W} \
    | {f"err_{w}" for w in _W}


def _dtype(col: str) -> str:
    if col in _STR_COLUMNS:
        return "str"
    if col in _INT_COLUMNS or col.endswith(_INT_SUFFIXES):
        return "int"
    return "float"


def read_table(path: Path, columns: Sequence[str]) -> tuple[dict[str, np.ndarray], int]:
    """Read a session CSV into numpy columns with the torn-last-line rule of
    :func:`youbotloc.files.read_log` (a last line without its newline was cut by a crash).

    Returns the columns and the number of rows dropped as torn (0 or 1). A missing file reads
    as no rows.

    Raises:
        SessionError: a wrong header, or a malformed row, naming the file and line.
    """
    kinds = [_dtype(c) for c in columns]
    width = len(columns)

    def parse(n: int, text: str) -> tuple[int, list[str]] | None:
        rec = next(csv.reader([text]), [])
        if n == 1:
            if tuple(rec) != tuple(columns):
                raise ValueError(f"expected columns {','.join(columns)}, got {rec}")
            return None
        if len(rec) != width:
            raise ValueError(f"expected {width} fields, got {len(rec)}")
        return n, rec

    try:
        got = read_log(path, parse, error=SessionError)
    except FileNotFoundError:
        return _to_arrays({c: [] for c in columns}, columns), 0
    if not got.items:
        return _to_arrays({c: [] for c in columns}, columns), got.torn
    lines = [n for n, _ in got.items]
    rows = [r for _, r in got.items]
    out: dict[str, np.ndarray] = {}
    for j, (c, k) in enumerate(zip(columns, kinds)):
        raw_col = [r[j] for r in rows]
        if k == "str":
            out[c] = np.asarray(raw_col, dtype=object)
            continue
        try:
            if k == "int":
                out[c] = np.array([int(v) for v in raw_col], dtype=np.int64)
            else:
                out[c] = np.array([float(v) for v in raw_col], dtype=np.float64)
        except ValueError:  # find the line for the message
            for i, v in enumerate(raw_col):
                try:
                    int(v) if k == "int" else float(v)
                except ValueError as err:
                    raise SessionError(f"{path}:{lines[i]}: {c}: {err}") from err
            raise
    return out, got.torn


def _to_arrays(cols: dict[str, list[Any]], columns: Sequence[str]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for c in columns:
        k = _dtype(c)
        dt: Any = object if k == "str" else (np.int64 if k == "int" else np.float64)
        out[c] = np.asarray(cols[c], dtype=dt) if cols[c] else np.zeros(0, dtype=dt)
    return out


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every object in a JSON-lines file (blank lines and non-objects left out), with the
    torn-last-line rule of :func:`youbotloc.files.read_log`. A missing file reads as empty.

    Raises:
        SessionError: a corrupt line (not the torn last one), naming the file and line.
    """
    def parse(_n: int, text: str) -> dict[str, Any] | None:
        if not text.strip():
            return None
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"corrupt line: {err}") from err
        return obj if isinstance(obj, dict) else None

    try:
        return read_log(path, parse, error=SessionError).items
    except FileNotFoundError:
        return []


def is_session(path: str | Path) -> bool:
    """True if ``path`` looks like a session folder."""
    p = Path(path)
    return (p / META_FILE).is_file() or (p / FRAMES_FILE).is_file()


def unfinished_sessions(root: str | Path) -> list[Path]:
    """Sessions directly under ``root`` (or ``root`` itself) whose recorder did not finish."""
    r = Path(root)
    cands = [r] + (sorted(p for p in r.iterdir() if p.is_dir()) if r.is_dir() else [])
    return [p for p in cands if (p / MARKER_FILE).exists()]


class Session:
    """A session folder opened for reading (also a session still being written or one whose
    recorder was killed). Tables load lazily as dicts of numpy columns.

    Attributes:
        path: the folder.
        meta: ``session.json`` (empty dict when it was never written).
        finished: false when the recorder did not stop cleanly.
    """

    def __init__(self, path: Path, meta: dict[str, Any], finished: bool) -> None:
        self.path = path
        self.meta = meta
        self.finished = finished
        self.torn_rows = 0
        #: the clock model's outlier gate when it is refitted (``timesync.outlier_sigma``)
        self.clock_outlier_sigma = TimesyncConfig().outlier_sigma

    @classmethod
    def open(cls, path: str | Path, *, clock_outlier_sigma: float | None = None) -> Session:
        """Open a session folder; :class:`SessionError` if it is not one.
        ``clock_outlier_sigma``: the outlier gate of :meth:`clock_model`'s refit (default
        ``timesync.outlier_sigma``'s)."""
        p = Path(path)
        if not p.is_dir():
            raise SessionError(f"{p}: no such session folder")
        if not is_session(p):
            raise SessionError(f"{p}: not a youbotloc session (no {META_FILE} or {FRAMES_FILE})")
        meta: dict[str, Any] = {}
        mp = p / META_FILE
        if mp.is_file():
            try:
                meta = json.loads(read_regular(mp, what="session metadata", error=SessionError))
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
                why = "nested too deep" if isinstance(err, RecursionError) else str(err)
                raise SessionError(f"{mp}: corrupt metadata: {why}") from err
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise SessionError(f"{mp}: not a youbotloc session file")
            version = meta.get("version", 0)
            if not isinstance(version, int) or isinstance(version, bool):
                raise SessionError(f"{mp}: session version {str(version)[:20]!r} unreadable")
            if version > VERSION:
                raise SessionError(f"{mp}: session version {meta.get('version')} is newer than "
                                   f"this youbotloc reads ({VERSION}); upgrade youbotloc")
        finished = not (p / MARKER_FILE).exists() and meta.get("state") in (
            "finished", "disk_full", "error")
        sess = cls(p, meta, finished)
        if clock_outlier_sigma is not None:
            sess.clock_outlier_sigma = clock_outlier_sigma
        return sess

    def __len__(self) -> int:
        """The number of frames."""
        return int(self.frames["t_ns"].size)

    @property
    def name(self) -> str:
        return str(self.meta.get("name") or self.path.name)

    @property
    def state(self) -> str:
        """``finished``, ``disk_full``, ``error``, or ``unfinished`` (killed / still running)."""
        return str(self.meta.get("state")) if self.finished else "unfinished"

    def _table(self, fname: str, columns: Sequence[str]) -> dict[str, np.ndarray]:
        cols, torn = read_table(self.path / fname, columns)
        if torn:
            log.info("%s: dropped %d torn row(s) at the end", self.path / fname, torn)
            self.torn_rows += torn
        return cols

    @functools.cached_property
    def frames(self) -> dict[str, np.ndarray]:
        """The frame index, sorted by capture time, without rows whose file is missing or
        empty (a crash or power loss)."""
        cols = self._table(FRAMES_FILE, FRAME_COLUMNS)
        if cols["file"].size:
            exists = np.array([_nonempty(self.path / f) for f in cols["file"]], dtype=bool)
            if not exists.all():
                log.info("%s: %d frame file(s) listed but missing or empty", self.path,
                         int((~exists).sum()))
            order = np.argsort(cols["t_ns"][exists], kind="stable")
            cols = {k: v[exists][order] for k, v in cols.items()}
        return cols

    @functools.cached_property
    def base(self) -> dict[str, np.ndarray]:
        """Base samples (encoders + odometry), in stamp order."""
        return _sorted(self._table(BASE_FILE, BASE_COLUMNS))

    @functools.cached_property
    def joints(self) -> dict[str, np.ndarray]:
        """Arm joint states, in stamp order."""
        return _sorted(self._table(JOINTS_FILE, JOINT_COLUMNS))

    @functools.cached_property
    def ground_truth(self) -> dict[str, np.ndarray] | None:
        """True poses (simulation / imported label topic) or ``None`` when not recorded."""
        if not (self.path / GROUND_TRUTH_FILE).is_file():
            return None
        return _sorted(self._table(GROUND_TRUTH_FILE, GROUND_TRUTH_COLUMNS))

    def events(self) -> list[dict[str, Any]]:
        """Everything noted in ``events.jsonl``."""
        return read_jsonl(self.path / EVENTS_FILE)

    def frame_path(self, i: int) -> Path:
        """The image file of frame row ``i``."""
        return self.path / str(self.frames["file"][i])

    def right_path(self, i: int) -> Path | None:
        """The right-eye file of frame row ``i`` (``right/<same name>``), or ``None`` when the
        session has no right eye for it."""
        p = self.path / RIGHT_DIR / Path(str(self.frames["file"][i])).name
        return p if _nonempty(p) else None

    @property
    def stereo_baseline_m(self) -> float | None:
        """The stereo baseline (m) recorded in session.json, or ``None`` for a mono session."""
        st = self.camera.get("stereo")
        if not isinstance(st, dict):
            return None
        try:
            b = float(st.get("baseline_m"))  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return None
        return b if math.isfinite(b) and b > 0 else None

    def clock_measurements(self) -> list[Any]:
        """The clock-offset measurements in ``clock.jsonl`` (timesync's measurement objects)."""
        path = self.path / CLOCK_FILE
        if not path.is_file():
            return []
        return read_measurements(path)

    def clock_model(self) -> Any:
        """The remote-to-host clock model refitted from ``clock.jsonl`` (``None`` without
        measurements; then remote stamps can only use the recorded ``t_local_ns``)."""
        ms = self.clock_measurements()
        if not ms:
            return None
        return fit_clock_model(ms, self.clock_outlier_sigma)

    @property
    def arm_pose(self) -> tuple[float, float, float, float, float] | None:
        """The arm pose during the recording (rad): the metadata's, else the joints' median."""
        q = (self.meta.get("arm") or {}).get("q")
        if q is not None and len(q) == 5:
            return tuple(float(v) for v in q)  # type: ignore[return-value]
        j = self.joints
        if j["t_ns"].size:
            return tuple(float(np.median(j[f"q{i}"])) for i in range(1, 6))  # type: ignore
        return None

    @property
    def camera(self) -> dict[str, Any]:
        """Camera facts: mode, eye, width, height, fps, calibration (from the metadata)."""
        return dict(self.meta.get("camera") or {})

    def span_ns(self) -> tuple[int, int] | None:
        """First and last frame capture time (host_mono) or ``None`` without frames."""
        t = self.frames["t_ns"]
        return (int(t[0]), int(t[-1])) if t.size else None

    def summary(self) -> dict[str, Any]:
        """Counts for ``dataset info`` / logs."""
        span = self.span_ns()
        return {"name": self.name, "state": self.state, "frames": int(self.frames["t_ns"].size),
                "base_samples": int(self.base["t_ns"].size),
                "joint_samples": int(self.joints["t_ns"].size),
                "ground_truth": None if self.ground_truth is None
                else int(self.ground_truth["t_ns"].size),
                "duration_s": 0.0 if span is None else (span[1] - span[0]) / 1e9}


def _nonempty(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


def _sorted(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    t = cols["t_ns"]
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        return {k: v[order] for k, v in cols.items()}
    return cols


def finite_or(v: float, default: float = 0.0) -> float:
    """``v`` if finite else ``default`` (for JSON metadata)."""
    return v if math.isfinite(v) else default
