"""The ``dataset_build:`` and ``dataset_import:`` sections: how ``youbotloc dataset build``
labels recorded sessions and how ``youbotloc dataset import`` takes an image sequence with
poses, and how both split the frames (``split:``, the same settings in either).

Each setting has its default and its check here and nowhere else; the command-line flags of
those commands are derived from these dataclasses (:mod:`youbotloc.config.flags`). The
time-block pattern's grammar lives here too (:func:`parse_block_pattern`), so that a bad
pattern in the file is refused with its line like any other value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from youbotloc.config.parse import check_fields
from youbotloc.errors import DatasetError, UsageError
from youbotloc.types import parse_size

#: the roles of a three-way split
ROLES = ("train", "select", "test")
#: the slowest and fastest frame rate ``fps`` may give (frames timed by their name order):
#: 100 s per frame to 10 kHz; a rate of 1e-300 would put the second frame past the int64
#: nanosecond range
MIN_FPS = 0.01
MAX_FPS = 10_000.0
#: the largest frame-to-pose (and frame-to-depth) time difference ``max_dt_s`` takes, seconds
MAX_DT_S = 3600.0
#: the smallest side of an ``image_size`` a dataset may store
MIN_IMAGE_SIDE = 8


@dataclass(frozen=True)
class BlockPattern:
    """How a time-block split cuts the recording: one period of consecutive segments, repeated.

    ``segments`` are ``(role, length)`` with role ``train``, ``select``, ``test`` or ``skip``
    (dropped from every role: the guard gap between roles). ``unit`` is ``s`` (lengths are
    seconds of capture time) or ``frames`` (lengths count frames in time order). ``offset``
    shifts the pattern's start, in the same unit. Example: the protocol "train on 160 of every
    200 frames, skip 10, test on 30" is ``train:160,skip:10,test:30`` in frames.
    """

    segments: tuple[tuple[str, float], ...]
    unit: str = "s"
    offset: float = 0.0

    @property
    def period(self) -> float:
        return float(sum(length for _, length in self.segments))

    def describe(self) -> str:
        suffix = "s" if self.unit == "s" else ""
        return ",".join(f"{r}:{length:g}{suffix}" for r, length in self.segments)

    def to_dict(self) -> dict[str, Any]:
        return {"pattern": self.describe(), "unit": self.unit, "offset": self.offset}


#: the default time-block protocol: in every 100 s, 60 s train, 14 s select, 20 s test, with
#: 2 s guard gaps wherever the role changes
DEFAULT_BLOCK_PATTERN = "train:60s,skip:2s,select:14s,skip:2s,test:20s,skip:2s"


def parse_block_pattern(text: str, *, offset: float = 0.0) -> BlockPattern:
    """Parse ``role:length[s],...`` (all lengths in seconds with ``s``, or all in frames)."""
    segs: list[tuple[str, float]] = []
    units: set[str] = set()
    for part in str(text).split(","):
        role, sep, length = part.strip().partition(":")
        role = role.strip().lower()
        if not sep or role not in (*ROLES, "skip"):
            raise DatasetError(f"split pattern {text!r}: each part is ROLE:LENGTH with ROLE "
                               "train, select, test or skip (e.g. train:160,skip:10,test:30)")
        length = length.strip().lower()
        unit = "s" if length.endswith("s") else "frames"
        units.add(unit)
        try:
            v = float(length[:-1] if unit == "s" else length)
        except ValueError as err:
            raise DatasetError(f"split pattern {text!r}: {part.strip()!r} has no length") from err
        if not math.isfinite(v) or v < 0 or (unit == "frames" and v != int(v)):
            raise DatasetError(f"split pattern {text!r}: bad length in {part.strip()!r}")
        if v > 0:
            segs.append((role, v))
    if len(units) > 1:
        raise DatasetError(f"split pattern {text!r}: mixes seconds and frames")
    roles = {r for r, _ in segs}
    if "train" not in roles or "test" not in roles:
        raise DatasetError(f"split pattern {text!r}: needs train and test segments")
    if not math.isfinite(offset) or offset < 0:
        raise DatasetError(f"split offset must be finite and >= 0, got {offset}")
    return BlockPattern(tuple(segs), units.pop(), float(offset))


def check_fractions(select_fraction: float, test_fraction: float) -> None:
    """Refuse random-split fractions outside ``[0, 1)`` or leaving nothing to train on."""
    for name, v in (("select", select_fraction), ("test", test_fraction)):
        if not (math.isfinite(v) and 0.0 <= v < 1.0):
            raise DatasetError(f"{name} fraction must be in [0, 1), got {v}")
    if select_fraction + test_fraction >= 1.0:
        raise DatasetError("select + test fractions must leave frames to train on")


@dataclass(frozen=True)
class SplitConfig:
    """How a dataset's frames are split into train, select and test rows (``split:`` of
    ``dataset_build`` and ``dataset_import``). Both splits are always written.

    Attributes:
        pattern: the time-block split: one period of segments, e.g. train:160,skip:10,test:30
            (frames) or train:60s,skip:2s,select:14s,skip:2s,test:20s,skip:2s (seconds).
        offset: shift the pattern's start (in its unit).
        select_fraction: random split: share of frames that select the model.
        test_fraction: random split: share of frames kept for the test.
        seed: random split seed.
    """

    pattern: str = DEFAULT_BLOCK_PATTERN
    offset: float = field(default=0.0, metadata={"min": 0.0, "max": 1e9})
    select_fraction: float = field(default=0.1, metadata={"min": 0.0, "max": 1.0})
    test_fraction: float = field(default=0.1, metadata={"min": 0.0, "max": 1.0})
    seed: int = field(default=0, metadata={"min": 0, "max": 2**32 - 1})

    def __post_init__(self) -> None:
        check_fields(self)
        try:
            check_fractions(self.select_fraction, self.test_fraction)
        except DatasetError as err:
            raise ValueError(str(err)) from None
        try:
            self.block_pattern()
        except DatasetError as err:
            raise ValueError(f"pattern: {err}") from None

    def block_pattern(self) -> BlockPattern:
        """The time-block pattern, parsed."""
        return parse_block_pattern(self.pattern, offset=self.offset)

    def random_params(self) -> dict[str, Any]:
        """The random split's parameters, as its split file records them."""
        return {"select_fraction": self.select_fraction, "test_fraction": self.test_fraction,
                "seed": self.seed}


@dataclass(frozen=True)
class ExternalLabelsConfig:
    """How an external pose log (``dataset build --labels-file``) is read
    (``dataset_build.external``).

    Attributes:
        format: csv, tum, bag, or auto (from the file name).
        topic: the pose topic, in a bag.
        clock: clock of the external times: host_mono (the frames' clock), host_realtime
            (Unix time, mapped with the session's recorded realtime-minus-monotonic) or bag
            (header stamps of a bag the session was imported from).
        time_offset_s: seconds added to every external time (manual alignment).
        frame: what the external poses locate: base or camera.
    """

    format: Literal["auto", "csv", "tum", "bag"] = "auto"
    topic: str | None = None
    clock: Literal["host_mono", "host_realtime", "bag"] = "host_mono"
    time_offset_s: float = field(default=0.0, metadata={"min": -1e9, "max": 1e9})
    frame: Literal["base", "camera"] = "base"

    def __post_init__(self) -> None:
        check_fields(self)


def check_image_size(text: str | None, what: str = "image_size") -> tuple[int, int] | None:
    """``"336x188"`` -> ``(336, 188)`` (``None`` stays ``None``), each side at least
    :data:`MIN_IMAGE_SIDE`; ``ValueError`` otherwise."""
    if text is None:
        return None
    try:
        return parse_size(text, what=f"{what}:", min_side=MIN_IMAGE_SIDE)
    except UsageError as err:
        raise ValueError(str(err)) from None


@dataclass(frozen=True)
class DatasetBuildConfig:
    """How ``youbotloc dataset build`` labels the frames of recorded sessions
    (``dataset_build:``).

    Attributes:
        label_source: auto (external with --labels-file; the simulator's ground truth only for
            frames the simulator rendered; else wheel odometry), ground_truth, odometry or
            external.
        base_frame: keep base-centre poses (default: move them to the camera with the
            session's arm pose and mount).
        image_size: store images resized to WxH, e.g. 336x188 (none: the originals, linked).
        tolerance_s: largest gap between the label samples around a frame, seconds.
        time_correction: map remote label stamps to the host clock with the session's clock
            model (off only for comparison).
        workers: threads that check and resize the images.
        plot: write trajectory.png.
        external: :class:`ExternalLabelsConfig`.
        split: :class:`SplitConfig`.
    """

    label_source: Literal["auto", "ground_truth", "odometry", "external"] = "auto"
    base_frame: bool = False
    image_size: str | None = None
    tolerance_s: float = field(default=0.1, metadata={"gt": 0.0, "max": 3600.0})
    time_correction: bool = True
    workers: int = field(default=2, metadata={"min": 1, "max": 64})
    plot: bool = True
    external: ExternalLabelsConfig = field(default_factory=ExternalLabelsConfig)
    split: SplitConfig = field(default_factory=SplitConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        check_image_size(self.image_size)

    @property
    def size(self) -> tuple[int, int] | None:
        """``image_size`` as ``(width, height)``, or ``None``."""
        return check_image_size(self.image_size)


@dataclass(frozen=True)
class ImportConfig:
    """How ``youbotloc dataset import`` reads an image sequence with poses
    (``dataset_import:``).

    Attributes:
        poses_format: the pose log's format: csv (t, x, y, yaw), tum (a trajectory),
            matrices (a folder of per-frame 4x4 camera-to-world matrices matched by file
            stem) or auto (from the name).
        depth_scale_m: metres per depth unit (none: TUM's 1/5000 for a TUM RGB-D folder;
            required with --depth).
        fps: time frames by their name order at this rate (when file names carry no
            timestamps; none: from the names).
        max_dt_s: largest frame-to-pose (and frame-to-depth) time difference, seconds (0.02:
            TUM's associate.py).
        labels_frame: what planar CSV poses locate: camera or base.
        plot: write trajectory.png.
        split: :class:`SplitConfig`.
    """

    poses_format: Literal["auto", "csv", "tum", "matrices"] = "auto"
    depth_scale_m: float | None = field(default=None, metadata={"gt": 0.0, "max": 1.0})
    fps: float | None = field(default=None, metadata={"min": MIN_FPS, "max": MAX_FPS})
    max_dt_s: float = field(default=0.02, metadata={"gt": 0.0, "max": MAX_DT_S})
    labels_frame: Literal["camera", "base"] = "camera"
    plot: bool = True
    split: SplitConfig = field(default_factory=SplitConfig)

    def __post_init__(self) -> None:
        check_fields(self)


def split_changes(pattern: BlockPattern | str | None) -> dict[str, Any]:
    """The :class:`SplitConfig` fields (``pattern``, ``offset``) of a time-block pattern
    given as text or parsed; ``{}`` for ``None`` (no change)."""
    if pattern is None:
        return {}
    if isinstance(pattern, BlockPattern):
        return {"pattern": pattern.describe(), "offset": pattern.offset}
    return {"pattern": str(pattern)}
