"""File replay (``camera.plugin: replay``): a recorded session, a folder, a glob or a video,
played as a camera (``stamp_source="file"``).

Frame ``meta`` keys: ``source_t_ns``, ``source_clock``, ``file``, ``index``, ``loop`` and, when
the frame is a JPEG or 8-bit PNG file shown as it is, ``source_bytes`` and ``source_format``
(``"jpeg"``/``"png"``: the recorder stores those bytes instead of encoding the image again).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from youbotloc.clock import HOST_MONO
from youbotloc.config import Config as Setup
from youbotloc.config import PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers.camera import zed
from youbotloc.drivers.camera.base import Captured, Eye, ThreadedCamera
from youbotloc.drivers.camera.doctor import plugin_params
from youbotloc.errors import ConfigError, SessionError, YoubotlocError
from youbotloc.record.session import FRAMES_FILE, read_table
from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")
INDEX_NAME = FRAMES_FILE


@dataclass(frozen=True)
class ReplayCameraConfig:
    """``camera: {plugin: replay, params: {...}}``.

    Attributes:
        path: a recorded session folder (``frames.csv`` + ``frames/``), its ``frames/`` folder or
            ``frames.csv``, a plain image folder (sorted by name), or a video file.
        pattern: for a plain image folder, a glob relative to ``path`` that picks the frames
            (``"*.jpg"``, ``"rgb/*.png"``); default every image file in the folder. A folder
            that mixes image kinds (colour JPEGs beside depth PNGs) without a pattern is
            replayed with a warning.
        fps: frame rate for an image folder without ``frames.csv`` (default 15) or to override a
            video's own rate.
        realtime: pace frames by their capture times (times ``1/speed``); false: as fast as the
            consumer takes them (every frame is delivered, none skipped).
        speed: playback speed factor in realtime mode.
        loop: start again at the end (else the camera is ``finished``).
        eye / layout / both_eyes: ``layout: auto`` splits frames whose size is a ZED
            side-by-side size (1344x376, 2560x720, ...) and keeps ``eye``.
        timestamps: ``replay`` stamps frames on ``ctx.clock``, starting when the consumer first
            asks for a frame and keeping the source's spacing (divided by ``speed``) and order,
            also with ``realtime: false`` (the stamps then run ahead of the clock); ``source``
            gives the recorded times themselves (clock ``host_mono`` of the recording for
            ``frames.csv``, ``file`` otherwise).
    """

    path: Path
    pattern: str | None = None
    fps: float | None = field(default=None, metadata={"gt": 0.0, "max": 10000.0})
    realtime: bool = True
    speed: float = field(default=1.0, metadata={"gt": 0.0, "max": 1000.0})
    loop: bool = False
    eye: Eye = "left"
    layout: Literal["auto", "sbs", "mono"] = "auto"
    both_eyes: bool = False
    timestamps: Literal["replay", "source"] = "replay"


DEFAULT_FOLDER_FPS = 15.0


def _natural_key(p: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


@dataclass(frozen=True)
class ReplayItem:
    """One frame of a replay source before it is read."""

    index: int
    t_src_ns: int
    file: Path | None = None


@dataclass(frozen=True)
class ReplayPlan:
    """What a replay path holds: its frames (images) or a video, and the source clock."""

    kind: Literal["images", "video"]
    path: Path
    items: tuple[ReplayItem, ...] = ()
    source_clock: str = "file"
    fps: float = DEFAULT_FOLDER_FPS
    index_file: Path | None = None


def read_frames_index(csv_path: Path) -> list[tuple[Path, int, dict[str, Any]]]:
    """Read a session's ``frames.csv``: ``(image path, t_ns, other columns)`` per row.

    The columns are ``file,t_ns`` and any of the session's other ``frames.csv`` columns
    (``clock``, ``seq``, ...; a column the session format does not know must hold numbers);
    they are parsed by the session reader (:func:`youbotloc.record.session.read_table`), which
    drops a torn last line (the recorder was killed mid-write), here with a warning. ``file`` is
    relative to the folder of ``frames.csv``; ``t_ns`` is the capture time on the clock named by
    the optional ``clock`` column (default ``host_mono`` of the recording host).

    Raises:
        SessionError: no ``file``/``t_ns`` header, the file cannot be read, or a row (not the
            last) that is malformed or has an empty file name.
    """
    try:
        with open(csv_path, newline="", encoding="utf-8", errors="replace") as fh:
            header = next(csv.reader(fh), [])
        if "file" not in header or "t_ns" not in header:
            raise SessionError(f"{csv_path}:1: expected columns file,t_ns, got "
                               f"{','.join(header) or 'nothing'}")
        cols, torn = read_table(csv_path, header)
    except OSError as err:
        raise SessionError(f"{csv_path}: cannot read: {err}") from err
    except csv.Error as err:
        raise SessionError(f"{csv_path}: not a CSV file: {err}") from err
    if torn:
        log.warning("%s: torn last line dropped", csv_path)
    names = [str(v).strip() for v in cols["file"]]
    out = []
    for i, name in enumerate(names):
        if not name:
            if i == len(names) - 1:
                log.warning("%s:%d: torn last line dropped (empty file name)", csv_path, i + 2)
                break
            raise SessionError(f"{csv_path}:{i + 2}: empty file name")
        extra = {k: v[i].item() if isinstance(v[i], np.generic) else v[i]
                 for k, v in cols.items() if k not in ("file", "t_ns") and k}
        out.append((csv_path.parent / name, int(cols["t_ns"][i]), extra))
    return out


def plan_replay(path: str | Path, fps: float | None = None, *,
                pattern: str | None = None) -> ReplayPlan:
    """Work out what ``path`` holds (see :class:`ReplayCameraConfig`), without reading images.

    Raises:
        ConfigError: the path does not exist, holds no images, or ``pattern`` matches none.
        SessionError: a ``frames.csv`` that cannot be read.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise ConfigError(f"replay: {p} does not exist")
    if pattern is not None:
        return _plan_pattern(p, pattern, fps)
    index: Path | None = None
    folder: Path | None = None
    if p.is_file():
        if p.suffix.lower() == ".csv":
            index = p
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            folder = p.parent
        else:
            return ReplayPlan(kind="video", path=p, fps=fps or 0.0)
    else:
        for candidate in (p / INDEX_NAME, p.parent / INDEX_NAME):
            if candidate.is_file():
                index = candidate
                break
        folder = p
    if index is not None:
        rows = read_frames_index(index)
        if not rows:
            raise SessionError(f"{index}: no frames listed")
        if folder is not None and folder != index.parent:
            # a frames/ folder given with frames.csv above it: keep rows inside the folder
            inside = [r for r in rows if r[0].parent.resolve() == folder.resolve()]
            rows = inside or rows
        order = sorted(range(len(rows)), key=lambda i: rows[i][1])
        if order != list(range(len(rows))):
            log.warning("%s: rows are not in time order; replaying them sorted by t_ns", index)
        items = tuple(ReplayItem(i, rows[j][1], rows[j][0]) for i, j in enumerate(order))
        if fps is not None:
            log.info("%s: using the recorded capture times; fps %g is ignored", index, fps)
        clock = (rows[0][2].get("clock") or "").strip() or HOST_MONO
        return ReplayPlan(kind="images", path=p, items=items, source_clock=clock,
                          fps=_rate_of(items) or DEFAULT_FOLDER_FPS, index_file=index)
    assert folder is not None
    files = sorted((f for f in folder.iterdir() if f.is_file()
                    and f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files and (folder / "frames").is_dir():
        return plan_replay(folder / "frames", fps)
    if not files:
        raise ConfigError(f"replay: {folder} holds no images ({', '.join(IMAGE_SUFFIXES)}) "
                          f"and no {INDEX_NAME}")
    kinds = sorted({_suffix_kind(f) for f in files})
    if len(kinds) > 1:
        log.warning("replay: %s mixes %s files; every one is replayed as a frame (set "
                    "camera.params.pattern, e.g. '*%s', to pick the colour frames)", folder,
                    " and ".join(kinds), files[0].suffix)
    return _plan_files(folder, files, fps)


def _suffix_kind(f: Path) -> str:
    s = f.suffix.lower()
    return ".jpg" if s == ".jpeg" else ".tif" if s == ".tiff" else s


def _plan_files(folder: Path, files: list[Path], fps: float | None) -> ReplayPlan:
    rate = fps or DEFAULT_FOLDER_FPS
    items = tuple(ReplayItem(i, int(round(i * 1e9 / rate)), f) for i, f in enumerate(files))
    return ReplayPlan(kind="images", path=folder, items=items, source_clock="file", fps=rate)


def _plan_pattern(p: Path, pattern: str, fps: float | None) -> ReplayPlan:
    """The image files under folder ``p`` that the glob ``pattern`` matches, in name order."""
    if not p.is_dir():
        raise ConfigError(f"replay: pattern {pattern!r} needs a folder, and {p} is not one")
    if Path(pattern).is_absolute() or ".." in Path(pattern).parts:
        raise ConfigError(f"replay: pattern {pattern!r} must be relative to {p}")
    files = sorted((f for f in p.glob(pattern) if f.is_file()
                    and f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files:
        raise ConfigError(f"replay: pattern {pattern!r} matches no image files in {p}")
    return _plan_files(p, files, fps)


def encoded_format(data: bytes) -> str | None:
    """``"jpeg"`` or ``"png"`` (8 bits per channel) when ``data`` is such a file, else None."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 25 and data[24] == 8:
        return "png"
    return None


def _read_image_file(path: Path) -> tuple[np.ndarray | None, dict[str, Any]]:
    """A frame file as BGR (``None`` when unreadable) and, for a JPEG or 8-bit PNG, its bytes
    (``source_bytes``/``source_format``: the recorder stores them as they are)."""
    try:
        data = path.read_bytes()
    except OSError:
        return None, {}
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    kind = encoded_format(data) if img is not None else None
    return img, ({"source_bytes": data, "source_format": kind} if kind else {})


def _rate_of(items: tuple[ReplayItem, ...]) -> float | None:
    if len(items) < 2:
        return None
    span = items[-1].t_src_ns - items[0].t_src_ns
    return (len(items) - 1) * 1e9 / span if span > 0 else None


class ReplayCamera(ThreadedCamera):
    """Replays an image folder, a recorded session's frames or a video as a camera.

    Args:
        config: the params.
        ctx: the device context (frames are stamped on its clock in ``replay`` timestamps).
    """

    Config = ReplayCameraConfig

    def __init__(self, config: ReplayCameraConfig, ctx: DeviceContext) -> None:
        super().__init__(ctx)
        self.config = config
        self._lockstep = not config.realtime
        self._plan: ReplayPlan | None = None
        self._iter: Iterator[tuple[np.ndarray | None, int, dict[str, Any]]] | None = None
        self._video: Any = None
        self._t0_replay = 0
        self._t0_src: int | None = None
        self._loop_n = 0
        self._loop_span_ns = 0
        self._pending_lost = 0
        self._count = 0
        self._asked = threading.Event()
        self._started = False
        self._last_stamp: int | None = None

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        """The replay source: what it holds, and listed files that are missing."""
        params, bad = plugin_params(cls, kind, spec, cfg)
        if bad is not None:
            return [bad]
        try:
            plan = plan_replay(params.path, params.fps, pattern=params.pattern)
        except YoubotlocError as err:
            return [Check("replay source", "fail", str(err), "point camera.params.path at a "
                          "session folder, an image folder or a video")]
        if plan.kind == "video":
            return [Check("replay source", "ok", f"video {plan.path}")]
        idx = f", times from {plan.index_file}" if plan.index_file else f", {plan.fps:g} fps"
        missing = sum(1 for it in plan.items if it.file is not None and not it.file.is_file())
        if missing:
            return [Check("replay source", "warn",
                          f"{len(plan.items)} frames{idx}; {missing} listed files are missing",
                          "the session was cut short or files were moved; they are skipped")]
        return [Check("replay source", "ok", f"{len(plan.items)} frames{idx}")]

    def _on_request(self) -> None:
        """The first :meth:`latest` / :meth:`next_frame` starts the replay's time line."""
        self._asked.set()

    def _wait_first_request(self) -> bool:
        """Hold the first frame until a consumer asks for one; True when stopped first."""
        while not self._asked.is_set():
            if self._stop.is_set():
                return True
            if self.clock.is_virtual:
                self.clock.sleep_ns(self.VIRTUAL_POLL_NS)
            else:
                self._stop.wait(0.01)
        return self._stop.is_set()

    def _connect(self) -> None:
        self._plan = plan_replay(self.config.path, self.config.fps, pattern=self.config.pattern)
        if self._plan.kind == "video":
            self._open_video()
        self._t0_replay = self.clock.now_ns()
        self._t0_src = None
        self._loop_n = 0
        self._started = False
        self._last_stamp = None
        self._iter = self._frames()

    def _open_video(self) -> None:
        assert self._plan is not None
        cap = cv2.VideoCapture(str(self._plan.path))
        if not cap.isOpened():
            cap.release()
            raise ConfigError(f"replay: {self._plan.path} is not a video OpenCV can read "
                              f"(and not an image folder or frames.csv)")
        fps = self.config.fps or float(cap.get(cv2.CAP_PROP_FPS)) or DEFAULT_FOLDER_FPS
        self._plan = dataclasses.replace(self._plan, fps=fps)
        self._video = cap

    def _disconnect(self) -> None:
        cap, self._video = self._video, None
        if cap is not None:
            cap.release()

    def _frames(self) -> Iterator[tuple[np.ndarray | None, int, dict[str, Any]]]:
        """(BGR image or None when unreadable, source time ns, meta) per frame, one pass."""
        plan = self._plan
        assert plan is not None
        if plan.kind == "images":
            for item in plan.items:
                assert item.file is not None
                img, meta = _read_image_file(item.file)
                yield img, item.t_src_ns, {"file": str(item.file), "index": item.index, **meta}
            return
        cap = self._video
        i = 0
        last_pos = -1.0
        while True:
            ok, img = cap.read()
            if not ok:
                return
            pos = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            if self.config.fps is None and (i == 0 or pos > last_pos):  # container times
                t_src = int(round(pos * 1e6))
            else:
                t_src = int(round(i * 1e9 / plan.fps))
            last_pos = pos
            yield img, t_src, {"file": str(plan.path), "index": i}
            i += 1

    def _restart(self) -> bool:
        """Begin the next loop; False when not looping."""
        if not self.config.loop or self._count == 0:
            return False
        plan = self._plan
        assert plan is not None
        if plan.kind == "video":
            self._disconnect()
            self._open_video()
        self._loop_n += 1
        self._iter = self._frames()
        return True

    def _capture(self) -> Captured | None:
        plan = self._plan
        assert plan is not None and self._iter is not None
        while True:
            if self._stop.is_set():
                return None
            try:
                img, t_src, meta = next(self._iter)
            except StopIteration:
                if not self._restart():
                    return None
                continue
            if self._t0_src is None:
                self._t0_src = t_src
            if self._loop_n == 0:
                self._loop_span_ns = max(self._loop_span_ns, t_src - self._t0_src
                                         + int(round(1e9 / plan.fps)))
            rel = t_src - self._t0_src + self._loop_n * self._loop_span_ns
            if img is None:
                self._pending_lost += 1
                log.warning("replay: cannot read %s; skipped", meta.get("file"))
                continue
            if not self._started:
                if self._wait_first_request():
                    return None
                self._started = True
                self._t0_replay = self.clock.now_ns() - int(round(rel / self.config.speed))
            self._count += 1
            due = self._t0_replay + int(round(rel / self.config.speed))
            if self.config.realtime and self._sleep_until(due):
                return None
            # replay stamps keep the source's spacing and order in both modes (without
            # realtime they run ahead of the clock): never the time the frame was read
            t_ns = self._t0_src + rel if self.config.timestamps == "source" else due
            if self._last_stamp is not None and t_ns <= self._last_stamp:
                t_ns = self._last_stamp + 1  # a source time that steps back keeps the order
            self._last_stamp = t_ns
            image, right = self._split(img)
            if image is not img:  # a side-by-side frame was split: the file is not this image
                meta.pop("source_bytes", None)
                meta.pop("source_format", None)
            lost, self._pending_lost = self._pending_lost, 0
            meta.update(source_t_ns=t_src, source_clock=plan.source_clock, loop=self._loop_n)
            return Captured(image=image, t_ns=t_ns, stamp_source="file", right=right,
                            dropped_before=lost, meta=meta)

    def _split(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        cfg = self.config
        h, w = img.shape[:2]
        sbs = cfg.layout == "sbs" or (cfg.layout == "auto"
                                      and zed.mode_for_sbs_size(w, h) is not None)
        if not sbs:
            return img, None
        left, right = zed.split_sbs(img)
        chosen = left if cfg.eye == "left" else right
        return np.ascontiguousarray(chosen), (np.ascontiguousarray(right) if cfg.both_eyes
                                              else None)

    def _frame_clock(self) -> str:
        if self.config.timestamps == "source" and self._plan is not None:
            return self._plan.source_clock
        return self.clock.name

    def __len__(self) -> int:
        """Frames in one pass (0 for a video until opened; then the container's count)."""
        if self._plan is None:
            return 0
        if self._plan.kind == "images":
            return len(self._plan.items)
        return int(self._video.get(cv2.CAP_PROP_FRAME_COUNT)) if self._video is not None else 0

    def describe(self) -> dict[str, Any]:
        plan = self._plan
        return {
            "plugin": "replay",
            "path": str(self.config.path),
            "source": plan.kind if plan else None,
            "index": str(plan.index_file) if plan and plan.index_file else None,
            "frames": len(self),
            "fps": plan.fps if plan else self.config.fps,
            "realtime": self.config.realtime,
            "speed": self.config.speed,
            "loop": self.config.loop,
            "eye": self.config.eye,
            "layout": self.config.layout,
            "timestamps": self.config.timestamps,
            "source_clock": plan.source_clock if plan else None,
        }
