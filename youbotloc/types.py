"""Stamped samples that flow from drivers to the recorder and the runtime.

Every sample has ``t_ns`` (int nanoseconds) and ``clock``, the name of the clock ``t_ns`` was
read on (see :mod:`youbotloc.clock`). All lengths are metres, all angles radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from youbotloc.errors import UsageError

#: the largest magnitude a robot reading may have (m, m/s, rad, rad/s): anything larger is a
#: corrupt number, not a pose or a speed of a youBot
MAX_ABS_READING = 1.0e4


def reading_problem(values: Iterable[float], limit: float = MAX_ABS_READING) -> str | None:
    """``None`` when every value is a finite number within ``limit``; else the reason the
    reading is refused: ``non_finite`` or ``absurd`` (the names counted in sessions and
    status)."""
    absurd = False
    for v in values:
        if not math.isfinite(v):
            return "non_finite"
        absurd = absurd or abs(v) > limit
    return "absurd" if absurd else None


#: the largest image side any part of youbotloc takes (the ZED's 2K eye is 2208 px wide)
MAX_IMAGE_SIDE = 8192


def parse_size(text: str, *, what: str = "size", min_side: int = 1,
               max_side: int = MAX_IMAGE_SIDE) -> tuple[int, int]:
    """``"336x188"`` -> ``(336, 188)``: the one ``WIDTHxHEIGHT`` parser.

    Raises:
        UsageError: not ``WxH`` with whole numbers, or a side outside ``min_side..max_side``.
    """
    w_text, sep, h_text = str(text).strip().lower().partition("x")
    if not sep or not w_text.isdigit() or not h_text.isdigit():
        raise UsageError(f"{what} {text!r}: expected WIDTHxHEIGHT, e.g. 336x188")
    w, h = int(w_text), int(h_text)
    if not (min_side <= w <= max_side and min_side <= h <= max_side):
        raise UsageError(f"{what} {text!r}: each side must be {min_side} to {max_side} px")
    return w, h

def parse_hostport(text: str, *, default_port: int | None = None,
                   default_host: str | None = None) -> tuple[str, int]:
    """``HOST:PORT``, ``[V6]:PORT`` or ``[V6]`` / a bare IPv6 address / ``HOST`` (with
    ``default_port``), or a bare ``PORT`` (with ``default_host``) to ``(host, port)``: the one
    network address parser (NTP servers, UDP sinks, the live viewer).

    Raises:
        ValueError: no host, a missing ``]``, or a port that is not 1..65535 (the message says
            which; callers put it in their own error).
    """
    text = str(text).strip()
    if default_host is not None and text.isdigit():
        host, port_s = default_host, text
    elif text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise ValueError("missing ']'")
        host, rest = text[1:end], text[end + 1:]
        if rest and not rest.startswith(":"):
            raise ValueError("expected [HOST]:PORT")
        port_s = rest[1:]
    elif text.count(":") == 1:
        host, port_s = text.split(":")
    else:
        host, port_s = text, ""
    if not host:
        raise ValueError("no host")
    if not port_s:
        if default_port is None:
            raise ValueError("no port (expected HOST:PORT)")
        return host, default_port
    if not port_s.isdigit():
        raise ValueError(f"port {port_s!r} is not a number")
    port = int(port_s)
    if not 1 <= port <= 65535:
        raise ValueError(f"port {port} must be 1..65535")
    return host, port


WHEEL_ORDER = ("LF", "RF", "LB", "RB")
ARM_JOINTS = ("arm_joint_1", "arm_joint_2", "arm_joint_3", "arm_joint_4", "arm_joint_5")


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: x, y in metres, yaw in radians (counter-clockwise, X forward, Y left)."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class WheelState:
    """The four wheel encoders at one read, in the order LF, RF, LB, RB.

    ``ticks`` are the raw int32 encoder counts; ``angle_rad`` the unwrapped wheel angles after
    the gear ratio; ``velocity_rad_s`` wheel angular velocities; ``error_flags`` the raw motor
    controller flags (see :mod:`youbotloc.youbot.motors` for the bit names).
    """

    t_ns: int
    clock: str
    ticks: tuple[int, int, int, int]
    angle_rad: tuple[float, float, float, float]
    velocity_rad_s: tuple[float, float, float, float]
    error_flags: tuple[int, int, int, int] = (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class Odometry:
    """Integrated wheel odometry in the odom frame, with the body twist."""

    t_ns: int
    clock: str
    x: float
    y: float
    yaw: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    @property
    def pose(self) -> Pose2D:
        return Pose2D(self.x, self.y, self.yaw)


@dataclass(frozen=True, slots=True)
class BaseSample:
    """One read of the base: encoders plus odometry, and (simulation only) the true pose.

    ``ground_truth`` stands in for an external label source (motion capture, ZED visual
    odometry); it is stamped on ``ground_truth_clock``, normally the host clock.
    """

    wheels: WheelState
    odometry: Odometry
    ground_truth: Pose2D | None = None
    ground_truth_t_ns: int | None = None
    ground_truth_clock: str | None = None

    @property
    def t_ns(self) -> int:
        return self.wheels.t_ns

    @property
    def clock(self) -> str:
        return self.wheels.clock


@dataclass(frozen=True, slots=True)
class JointState:
    """The five arm joints: driver/URDF angles in radians, velocities in rad/s."""

    t_ns: int
    clock: str
    position_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    error_flags: tuple[int, ...] = (0, 0, 0, 0, 0)
    calibrated: bool = True


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One camera image (the configured eye), BGR uint8 ``(h, w, 3)``.

    ``stamp_source`` says where ``t_ns`` came from: ``"v4l2_buffer"`` (start of exposure, mapped
    to the host clock), ``"dequeue"`` (host time at read), ``"sim"``, or ``"file"`` (replay).
    ``dropped_before`` counts frames the driver knows it lost since the previous frame.
    """

    t_ns: int
    clock: str
    seq: int
    image: np.ndarray
    stamp_source: str
    right: np.ndarray | None = None
    dropped_before: int = 0
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """A pose published by the runtime.

    ``t_ns`` is the capture time of the frame it came from (host clock); ``latency_ns`` the time
    from capture to publication; ``covariance`` the 3x3 (x, y, yaw) covariance, row-major.
    ``source`` names the path that produced it: ``"cnn"`` (a raw model output),
    ``"geometric"`` (an accepted map-localizer fix) or ``"fused"`` (the odometry filter).
    For fused poses ``fix_source`` says what the estimate rests on: the path of the newest fix
    the filter took (``"cnn"`` / ``"geometric"``), or ``"odometry"`` when that fix is older
    than ``runtime.fusion.odometry_only_after_s`` (dead reckoning); raw poses repeat their
    ``source``. ``compute_ns`` is the wall-clock compute time of the model or localizer call
    (``time.perf_counter``), also under a virtual clock; 0 for fused poses.
    """

    t_ns: int
    clock: str
    x: float
    y: float
    yaw: float
    covariance: tuple[float, ...] = (0.0,) * 9
    latency_ns: int = 0
    source: str = "cnn"
    frame_seq: int = -1
    fix_source: str = ""
    compute_ns: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Any) -> PoseEstimate:
        """A pose from :meth:`to_dict`'s object (a ``run --jsonl`` line); keys it does not
        know are ignored (a newer writer's).

        Raises:
            ValueError: not an object, a missing key, or a value of the wrong type.
        """
        if not isinstance(d, dict):
            raise ValueError(f"a pose is a JSON object, not {type(d).__name__}")
        out: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                if f.name in ("t_ns", "clock", "x", "y", "yaw"):
                    raise ValueError(f"a pose without {f.name!r}")
                continue
            v = d[f.name]

            def number(c: Any) -> bool:
                return isinstance(c, (int, float)) and not isinstance(c, bool)
            if f.name in ("clock", "source", "fix_source"):
                ok, want = isinstance(v, str), "a string"
            elif f.name in ("x", "y", "yaw"):
                ok, want = number(v), "a number"
                v = float(v) if ok else v
            elif f.name == "covariance":
                ok = isinstance(v, list) and len(v) == 9 and all(number(c) for c in v)
                want = "a list of 9 numbers"
                v = tuple(float(c) for c in v) if ok else v
            else:  # the int fields: times, frame_seq
                ok, want = isinstance(v, int) and not isinstance(v, bool), "an integer"
            if not ok:
                raise ValueError(f"pose {f.name!r}: {str(v)[:40]!r} is not {want}")
            out[f.name] = v
        return cls(**out)
