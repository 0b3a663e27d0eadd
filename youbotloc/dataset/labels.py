"""Label sources: where the pose of each frame comes from.

* ``odometry``: the session's wheel odometry (``base.csv``), its remote stamps corrected to the
  host clock with the clock model refitted from ``clock.jsonl``;
* ``ground_truth``: the simulator's true pose (``ground_truth.csv``) or an imported label topic;
* ``external``: a pose log: CSV (``t``/``t_ns``/``time``/``timestamp`` column, ``x``, ``y`` and
  ``yaw`` (rad), ``yaw_deg`` or a quaternion ``qx,qy,qz,qw``), a TUM trajectory
  (``timestamp tx ty tz qx qy qz qw``, seconds) or a bag topic (``nav_msgs/Odometry``,
  ``geometry_msgs/PoseStamped`` / ``PoseWithCovarianceStamped``), e.g. ZED visual odometry or
  motion capture.

Every source gives a :class:`LabelTrack` on the frames' clock (``host_mono``).
"""

from __future__ import annotations

import csv
import decimal
import io
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from youbotloc.config.dataset import ExternalLabelsConfig
from youbotloc.errors import DatasetError, SessionError
from youbotloc.files import read_text
from youbotloc.record.bag import iter_messages, pose_of
from youbotloc.record.session import Session

log = logging.getLogger(__name__)

LabelSource = Literal["ground_truth", "odometry", "external"]


@dataclass(frozen=True)
class LabelTrack:
    """Poses over time, on the frames' clock. ``frame`` says what they locate: ``base``
    (base_link centre) or ``camera``."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    source: str
    frame: str = "base"
    correction: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def sorted(self) -> LabelTrack:
        order = np.argsort(self.t_ns, kind="stable")
        t = self.t_ns[order]
        keep = np.ones(t.size, dtype=bool)
        keep[1:] = np.diff(t) > 0  # duplicate stamps: keep the first
        o = order[keep]
        return LabelTrack(self.t_ns[o], self.x[o], self.y[o], self.yaw[o], self.source,
                          self.frame, self.correction)


@dataclass(frozen=True)
class ExternalLabels:
    """An external pose log.

    Attributes:
        path: the file (CSV, TUM) or bag (ROS 1 ``.bag``, ROS 2 folder or ``.mcap``).
        format: ``csv``, ``tum``, ``bag``, or ``auto`` (from the name).
        topic: the pose topic, for bags.
        clock: what its times are on: ``host_mono`` (the frames' clock), ``host_realtime``
            (Unix time; mapped with the session's recorded realtime-minus-monotonic), or
            ``bag`` (header stamps of a bag the session was imported from: same clock).
        time_offset_s: added to every external time after the mapping (manual alignment).
        frame: ``base`` or ``camera``: what the poses locate.
    """

    path: Path
    format: Literal["auto", "csv", "tum", "bag"] = ExternalLabelsConfig.format
    topic: str | None = ExternalLabelsConfig.topic
    clock: Literal["host_mono", "host_realtime", "bag"] = ExternalLabelsConfig.clock
    time_offset_s: float = ExternalLabelsConfig.time_offset_s
    frame: Literal["base", "camera"] = ExternalLabelsConfig.frame

    @classmethod
    def from_config(cls, path: Path, cfg: ExternalLabelsConfig) -> ExternalLabels:
        """The pose log at ``path``, read as the ``dataset_build.external`` settings say
        (the defaults above are that section's)."""
        return cls(Path(path), cfg.format, cfg.topic, cfg.clock, cfg.time_offset_s, cfg.frame)


def yaw_from_quaternion(qx: np.ndarray | float, qy: np.ndarray | float,
                        qz: np.ndarray | float, qw: np.ndarray | float) -> np.ndarray:
    """Heading (rotation about z) of quaternions, rad in (-pi, pi]."""
    qx, qy, qz, qw = (np.asarray(v, dtype=np.float64) for v in (qx, qy, qz, qw))
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _frames_clock(session: Session) -> str:
    c = session.frames["clock"]
    return str(c[0]) if c.size else "host_mono"


def _to_frames_clock(session: Session, t: np.ndarray, clock: str, t_local: np.ndarray | None,
                     *, correct: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """Stamps on ``clock`` mapped to the frames' clock; returns them and how it was done."""
    fclock = _frames_clock(session)
    if clock == fclock or not correct:
        method = "none" if clock == fclock else "disabled"
        return t.astype(np.int64), {"method": method, "from_clock": clock, "to_clock": fclock}
    try:
        model = session.clock_model()
    except SessionError:
        raise
    except Exception as err:
        log.warning("%s: clock model fit failed (%s); using the recorded corrections",
                    session.path, err)
        model = None
    if model is not None:
        ms = session.clock_measurements()
        out = np.asarray(model.to_local_array(t.astype(np.int64)), dtype=np.int64)
        info: dict[str, Any] = {"method": "clock_model", "from_clock": clock, "to_clock": fclock,
                                "measurements": len(ms)}
        if t.size:
            info["offset_ms_start"] = float(t[0] - out[0]) / 1e6
            info["offset_ms_end"] = float(t[-1] - out[-1]) / 1e6
        return out, info
    if t_local is not None and t_local.size and np.all(t_local >= 0):
        return t_local.astype(np.int64), {"method": "recorded", "from_clock": clock,
                                          "to_clock": fclock}
    log.warning("%s: no clock measurements; %s stamps used uncorrected", session.path, clock)
    return t.astype(np.int64), {"method": "uncorrected", "from_clock": clock, "to_clock": fclock}


def odometry_track(session: Session, *, correct: bool = True) -> LabelTrack:
    """The session's wheel odometry on the frames' clock."""
    b = session.base
    if b["t_ns"].size == 0:
        raise DatasetError(f"{session.path}: no base samples for odometry labels")
    clock = str(b["clock"][0])
    t, info = _to_frames_clock(session, b["t_ns"], clock, b["t_local_ns"], correct=correct)
    return LabelTrack(t, b["x"], b["y"], b["yaw"], "odometry", "base", info).sorted()


#: camera plugins (``describe()["plugin"]`` or the config's plugin name) by what they deliver
_SIM_CAMERAS = {"simcamera", "sim"}
_REPLAY_CAMERAS = {"replay", "replaycamera"}
_REAL_CAMERAS = {"v4l2", "v4l2camera", "zed", "zedcamera", "ros2", "ros2camera"}
_SIM_ARMS = {"simarm", "sim"}


def _plugin(session: Session, kind: str) -> str:
    dev = (session.meta.get("devices") or {}).get(kind) or {}
    name = dev.get("plugin") if isinstance(dev, dict) else None
    if not name:
        cfg = ((session.meta.get("config") or {}).get(kind) or {})
        name = cfg.get("plugin") if isinstance(cfg, dict) else None
    return str(name or "").lower()


def frame_source(session: Session) -> str:
    """Where a session's frames came from: ``sim`` (the simulator's renderer), ``bag`` (an
    imported bag: its label topic belongs to the same frames), ``replay`` (files replayed),
    ``camera`` (a real camera), or ``unknown`` (a plugin this release does not know)."""
    if (session.meta.get("source") or {}).get("bag"):
        return "bag"
    name = _plugin(session, "camera")
    if name in _SIM_CAMERAS:
        return "sim"
    if name in _REPLAY_CAMERAS:
        return "replay"
    if name in _REAL_CAMERAS:
        return "camera"
    return "unknown"


def simulated_arm(session: Session) -> bool:
    """True when the session's arm pose came from the simulated arm."""
    return _plugin(session, "arm") in _SIM_ARMS


def auto_label_source(sessions: list[Session], *, external: bool = False) -> str:
    """What ``--labels auto`` picks: ``external`` when a pose log is given; the simulator's
    ground truth only when every session's frames came from the simulator (or the bag its
    label topic came with); wheel odometry when every session has real odometry. Otherwise
    :class:`DatasetError` says what to pass."""
    if external:
        return "external"
    src = {s.path: frame_source(s) for s in sessions}
    if all(s.ground_truth is not None and s.ground_truth["t_ns"].size
           and src[s.path] in ("sim", "bag", "unknown") for s in sessions):
        return "ground_truth"
    foreign = [s for s in sessions if src[s.path] in ("replay", "camera")]
    sim_base = [s for s in foreign if _plugin(s, "base") in ("simbase", "sim")]
    if sim_base:
        raise DatasetError(f"{sim_base[0].path}: frames came from a {src[sim_base[0].path]} "
                           "camera while the base was simulated: neither the simulator's "
                           "ground truth nor its odometry describes them; pass --labels-file "
                           "FILE with the frames' poses (or use youbotloc dataset import)")
    if all(s.base["t_ns"].size for s in sessions):
        return "odometry"
    raise DatasetError("no label source fits every session (no ground truth from the "
                       "simulator, no odometry); pass --labels-file FILE")


def ground_truth_track(session: Session, *, correct: bool = True) -> LabelTrack:
    """The simulator's true pose (or an imported label topic) on the frames' clock.

    Refused for frames that did not come from the simulator (a replay, a real camera): the
    simulator's pose says nothing about them."""
    src = frame_source(session)
    if src in ("replay", "camera"):
        raise DatasetError(f"{session.path}: frames came from a {src} camera "
                           f"({_plugin(session, 'camera')}), not the simulator: its ground "
                           "truth does not label them; pass --labels-file FILE (external) or "
                           "--labels odometry")
    if src == "unknown":
        log.info("%s: camera plugin %r unknown; taking its frames as the simulated world's",
                 session.path, _plugin(session, "camera"))
    g = session.ground_truth
    if g is None or g["t_ns"].size == 0:
        raise DatasetError(f"{session.path}: no ground truth recorded (only simulated or "
                           "imported sessions have one); use --labels odometry or external")
    clock = str(g["clock"][0])
    t, info = _to_frames_clock(session, g["t_ns"], clock, None, correct=correct)
    return LabelTrack(t, g["x"], g["y"], g["yaw"], "ground_truth", "base", info).sorted()


_T_COLS = ("t_ns", "t", "time", "timestamp", "stamp", "%time", "field.header.stamp")


def read_pose_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(t_ns, x, y, yaw)`` from a CSV with a header. Times: integer ns (``t_ns``,
    ``%time``: rostopic echo -p), or seconds (float) otherwise."""
    try:
        text = read_text(path, what="pose log", error=DatasetError)  # a BOM is dropped
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: no such pose log") from err
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if len(rows) < 2:
        raise DatasetError(f"{path}: no pose rows")
    header = [h.strip().lower() for h in rows[0]]
    idx = {h: i for i, h in enumerate(header)}

    def col(*names: str) -> int | None:
        for n in names:
            for h, i in idx.items():
                if h == n or h.endswith("." + n) or h.endswith("/" + n):
                    return i
        return None
    it = next((idx[c] for c in _T_COLS if c in idx), None)
    ix, iy = col("x", "x_m", "position.x"), col("y", "y_m", "position.y")
    if it is None or ix is None or iy is None:
        raise DatasetError(f"{path}: needs a time column ({', '.join(_T_COLS[:4])}) and x, y "
                           f"columns; got {','.join(rows[0])}")
    iyaw, iyd = col("yaw", "yaw_rad", "theta"), col("yaw_deg")
    iq = [col(n) for n in ("qx", "qy", "qz", "qw")]
    if iq[0] is None:
        iq = [col(f"orientation.{n}") for n in "xyzw"]
    if iyaw is None and iyd is None and any(i is None for i in iq):
        raise DatasetError(f"{path}: needs yaw (rad), yaw_deg, or qx,qy,qz,qw columns")
    tname = header[it]
    t_list: list[int] = []
    data: list[list[float]] = []
    for lineno, r in enumerate(rows[1:], start=2):
        if not r or all(not c.strip() for c in r):
            continue
        try:
            ts = r[it].strip()
            t_list.append(check_ns(int(ts), ts) if tname in ("t_ns", "%time") or
                          (ts.isdigit() and len(ts) > 13) else seconds_to_ns(ts))
            if iyaw is not None:
                yaw = float(r[iyaw])
            elif iyd is not None:
                yaw = math.radians(float(r[iyd]))
            else:
                qx, qy, qz, qw = (float(r[i]) for i in iq)  # type: ignore[index]
                yaw = float(yaw_from_quaternion(qx, qy, qz, qw))
            data.append([float(r[ix]), float(r[iy]), yaw])
        except (ValueError, IndexError, OverflowError) as err:
            raise DatasetError(f"{path}:{lineno}: {err}") from err
    a = np.asarray(data, dtype=np.float64).reshape(-1, 3)
    return np.asarray(t_list, dtype=np.int64), a[:, 0], a[:, 1], a[:, 2]


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(n, 3, 3)`` of unit quaternions ``(n, 4)`` as ``qx, qy, qz, qw``
    (normalised here; a zero or non-finite quaternion gives NaN)."""
    q = np.asarray(q, np.float64).reshape(-1, 4)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


#: the int64 nanosecond range every stored time must fit (up to the year 2262 in Unix time)
NS_MIN, NS_MAX = -(2**63), 2**63 - 1


def check_ns(t_ns: int, text: str = "") -> int:
    """``t_ns`` when it fits int64 nanoseconds; :class:`ValueError` naming ``text`` (the
    number as written) otherwise."""
    if not NS_MIN <= t_ns <= NS_MAX:
        raise ValueError(f"time {(text or str(t_ns))[:40]!r} is past the int64 nanosecond "
                         "range (year 2262)")
    return t_ns


def seconds_to_ns(text: str) -> int:
    """A decimal number of seconds (``1305031102.175304``) as int ns, exactly (no float
    rounding); :class:`ValueError` when it is not a finite number or past int64 ns."""
    try:
        d = decimal.Decimal(text.strip())
    except decimal.InvalidOperation as err:
        raise ValueError(f"not a time in seconds: {text!r}") from err
    if not d.is_finite():
        raise ValueError(f"time not finite: {text!r}")
    if abs(d) > 10**10:  # past int64 ns either way; no 1e999999 digits made
        raise ValueError(f"time {text.strip()[:40]!r} is past the int64 nanosecond range "
                         "(year 2262)")
    return check_ns(int((d * 1_000_000_000).to_integral_value(decimal.ROUND_HALF_EVEN)), text)


def tum_lines(path: Path, *, commas: bool = False) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` of a TUM text file (trajectories, ``rgb.txt``...): fields
    split on white space (and commas with ``commas``), blank and ``#`` lines skipped."""
    try:
        lines = read_text(path, what="TUM text file", error=DatasetError).splitlines()
    except FileNotFoundError as err:
        raise DatasetError(f"{path}: no such file") from err
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield lineno, (s.replace(",", " ") if commas else s).split()


def read_tum_poses(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_ns, xyz (n, 3), quaternion (n, 4) qx qy qz qw)`` of a TUM trajectory:
    ``timestamp tx ty tz qx qy qz qw`` per line (seconds; ``#`` comments)."""
    t_list, rows = [], []
    for lineno, parts in tum_lines(path, commas=True):
        if len(parts) != 8:
            raise DatasetError(f"{path}:{lineno}: a TUM line has 8 fields "
                               f"(timestamp tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            v = [float(p) for p in parts]
            t_list.append(seconds_to_ns(parts[0]))
        except (ValueError, OverflowError) as err:
            raise DatasetError(f"{path}:{lineno}: {err}") from err
        rows.append(v[1:])
    if not rows:
        raise DatasetError(f"{path}: no poses")
    a = np.asarray(rows, np.float64)
    return np.asarray(t_list, dtype=np.int64), a[:, :3], a[:, 3:]


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(t_ns, x, y, yaw)`` from a TUM trajectory: ``timestamp tx ty tz qx qy qz qw``."""
    t, xyz, q = read_tum_poses(path)
    yaw = yaw_from_quaternion(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    return t, xyz[:, 0], xyz[:, 1], yaw


def read_bag_poses(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """``(t_ns, x, y, yaw)`` of a pose topic in a ROS 1 / ROS 2 bag (header stamps)."""
    t_list, rows = [], []
    for t_ns, _topic, msg, msgtype in iter_messages(path, [topic]):
        p = pose_of(msg, msgtype)
        if p is None:
            raise DatasetError(f"{path}: topic {topic} has type {msgtype}, not a pose "
                               "(nav_msgs/Odometry, geometry_msgs/PoseStamped, ...)")
        stamp, x, y, yaw = p
        t_list.append(stamp if stamp > 0 else t_ns)
        rows.append((x, y, yaw))
    if not rows:
        raise DatasetError(f"{path}: no messages on {topic}")
    a = np.asarray(rows)
    return np.asarray(t_list, dtype=np.int64), a[:, 0], a[:, 1], a[:, 2]


def external_track(ext: ExternalLabels, session: Session) -> LabelTrack:
    """An external pose log mapped to the session's frames' clock."""
    p = Path(ext.path)
    fmt_ = ext.format
    if fmt_ == "auto":
        if p.is_dir() or p.suffix in (".bag", ".mcap", ".db3"):
            fmt_ = "bag"
        elif p.suffix in (".tum", ".txt"):
            fmt_ = "tum"
        else:
            fmt_ = "csv"
    if not p.exists():
        raise DatasetError(f"{p}: no such label file")
    if fmt_ == "bag":
        if not ext.topic:
            raise DatasetError(f"{p}: a bag label source needs a topic (--label-topic)")
        t, x, y, yaw = read_bag_poses(p, ext.topic)
    elif fmt_ == "tum":
        t, x, y, yaw = read_tum(p)
    else:
        t, x, y, yaw = read_pose_csv(p)
    info: dict[str, Any] = {"method": "external", "from_clock": ext.clock,
                            "time_offset_s": ext.time_offset_s}
    if ext.clock == "host_realtime":
        start = session.meta.get("start") or {}
        if "host_realtime_ns" not in start or "host_mono_ns" not in start:
            raise DatasetError(f"{session.path}: session metadata lacks start times; cannot "
                               "map host_realtime label times")
        d = int(start["host_realtime_ns"]) - int(start["host_mono_ns"])
        t = t - d
        info["realtime_minus_mono_ns"] = d
    t = t + int(round(ext.time_offset_s * 1e9))
    return LabelTrack(t, x, y, yaw, f"external:{p.name}", ext.frame, info).sorted()


def track_for(session: Session, source: str, external: ExternalLabels | None = None, *,
              correct: bool = True) -> LabelTrack:
    """The label track of ``source`` for one session."""
    if source == "odometry":
        return odometry_track(session, correct=correct)
    if source == "ground_truth":
        return ground_truth_track(session, correct=correct)
    if source == "external":
        if external is None:
            raise DatasetError("label source 'external' needs a pose log (--labels-file)")
        return external_track(external, session)
    raise DatasetError(f"unknown label source {source!r} (ground_truth, odometry, external)")
