"""The ``runtime:`` section: ``youbotloc run`` (the live pose runtime)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from youbotloc.types import parse_hostport


@dataclass(frozen=True)
class FusionConfig:
    """Wheel-odometry fusion: an EKF on the ``map -> odom`` correction.

    The filter state is the offset between the odometry frame and the map; odometry moves the
    robot inside ``odom`` and grows the offset's uncertainty with distance travelled, CNN fixes
    (at their capture time) correct it. Output comes at ``odom_rate_hz``.

    Attributes:
        enabled: fuse with wheel odometry.
        gate_chi2: Mahalanobis gate on CNN fixes (chi-square, 3 dof); fixes beyond it are
            rejected.
        cnn_sigma_xy_m, cnn_sigma_yaw_rad: the standard deviations of a CNN fix.
        odom_sigma_per_m: odometry position noise per metre travelled (standard deviation).
        odom_sigma_yaw_per_rad: odometry heading noise per radian turned.
        odom_rate_hz: how often the base is read and a fused pose published.
        reinit_after_rejects: after this many rejected fixes in a row the filter restarts from
            the next fix (the robot was lifted or the odometry jumped), unless another path
            (the map) had a fix accepted within history_s of it: an imprecise path never
            overrules it.
        history_s: odometry history kept to place delayed fixes at their capture time.
        max_abs_m: odometry and fixes farther than this from the origin (m) are absurd:
            refused, counted.
        odometry_only_after_s: a fused pose whose newest fix is older than this says
            fix_source: odometry.
        odometry_gap_s: odometry samples whose stamps are further apart than this are a gap
            (the base's link dropped): logged, and counted in the run summary.
    """

    enabled: bool = True
    gate_chi2: float = field(default=16.0, metadata={"gt": 0.0})
    cnn_sigma_xy_m: float = field(default=0.10, metadata={"gt": 0.0})
    cnn_sigma_yaw_rad: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_per_m: float = field(default=0.05, metadata={"gt": 0.0})
    odom_sigma_yaw_per_rad: float = field(default=0.05, metadata={"gt": 0.0})
    odom_rate_hz: float = field(default=50.0, metadata={"gt": 0.0, "max": 1000.0})
    reinit_after_rejects: int = field(default=10, metadata={"min": 1})
    history_s: float = field(default=2.0, metadata={"gt": 0.0, "max": 60.0})
    max_abs_m: float = field(default=10_000.0, metadata={"gt": 0.0})
    odometry_only_after_s: float = field(default=2.0, metadata={"gt": 0.0})
    odometry_gap_s: float = field(default=0.5, metadata={"gt": 0.0, "max": 600.0})


@dataclass(frozen=True)
class LocalizerRuntimeConfig:
    """The geometric map localizer in the runtime (``runtime.localizer``).

    It runs on its own thread, always on the newest frame (frames it could not take are
    dropped, never queued), with the fused estimate at the frame's capture time as its prior.
    Accepted fixes go into the fusion with their own covariance (the map's calibrated scale, each
    standard deviation at least the ``min_sigma_*`` floor).

    Attributes:
        enabled: run the geometric map localizer.
        map: the map file (youbotloc map build); required when enabled.
        map_sha256: the map file's SHA-256 (64 hex digits): any other file is refused.
        max_rate_hz: at most this many localizations per second (0: as fast as the CPU
            allows).
        threads: deprecated: ``localizer.threads`` (the localizer's own section) is the one
            home; a value here still applies where that is unset, with a warning.
        cov_scale: deprecated: the map's calibrated ``cov_scale`` (``localizer.cov_scale``
            overrides it) is the one home; a value here still multiplies the fix covariance,
            with a warning.
        min_sigma_xy_m, min_sigma_yaw_rad: the floor of a fix's standard deviations.
        max_fix_age_s: a fix for a frame captured longer ago than this is stale: counted, not
            fused.
        prior: the prior handed to the localizer: geometric: the fused estimate at the
            frame's capture time while the filter rests on a geometric fix at most
            prior_max_age_s old (odometry since the last fix), else none (global retrieval:
            the CNN's covariance is a configured guess, and a wrong CNN prior would gate the
            right place out); fused: always the fused estimate; none: never a prior.
        prior_max_age_s: see prior.
    """

    enabled: bool = False
    map: Path | None = None
    map_sha256: str | None = None
    max_rate_hz: float = field(default=0.0, metadata={"min": 0.0, "max": 1000.0})
    threads: int | None = field(default=None, metadata={"min": 0, "max": 256})
    cov_scale: float | None = field(default=None, metadata={"gt": 0.0, "max": 1e6})
    min_sigma_xy_m: float = field(default=0.005, metadata={"gt": 0.0, "max": 10.0})
    min_sigma_yaw_rad: float = field(default=0.002, metadata={"gt": 0.0, "max": 3.2})
    max_fix_age_s: float = field(default=1.0, metadata={"gt": 0.0, "max": 60.0})
    prior: Literal["geometric", "fused", "none"] = "geometric"
    prior_max_age_s: float = field(default=5.0, metadata={"gt": 0.0, "max": 3600.0})

    def validate(self) -> None:
        if self.enabled and self.map is None:
            raise ValueError("enabled: true needs map (a map file from 'youbotloc map build')")
        h = self.map_sha256
        if h is not None and (len(h) != 64 or any(c not in "0123456789abcdef" for c in h)):
            raise ValueError(f"map_sha256: expected 64 lowercase hex digits, got {h!r}")


@dataclass(frozen=True)
class ViewerConfig:
    """The Foxglove views of a run (``runtime.viewer``): a live WebSocket server, and what an
    MCAP recording of the same topics (``run --mcap``) holds (docs/views.md).

    Attributes:
        address: serve a live Foxglove WebSocket at [HOST:]PORT (a bare port listens on
            localhost only); none: no live viewer.
        jpeg_rate_hz: camera images per second sent as JPEG, at most (runtime clock).
        jpeg_quality: JPEG quality of those images, 1 to 100.
        image_max_width: images wider than this are scaled down before encoding (0: as they
            are); the inlier matches are scaled with them.
        trail_length: poses kept in each pose trail.
        trail_rate_hz: each trail is sent at most this often (the newest poses go at their
            own rate).
        scene_max_points: map points shown at most (an even subset of a larger map).
        max_matches: inlier matches drawn per localized frame at most.
    """

    address: str | None = None
    jpeg_rate_hz: float = field(default=5.0, metadata={"gt": 0.0, "max": 1000.0})
    jpeg_quality: int = field(default=75, metadata={"min": 1, "max": 100})
    image_max_width: int = field(default=0, metadata={"min": 0, "max": 8192})
    trail_length: int = field(default=1000, metadata={"min": 2, "max": 1_000_000})
    trail_rate_hz: float = field(default=2.0, metadata={"gt": 0.0, "max": 1000.0})
    scene_max_points: int = field(default=50_000, metadata={"min": 0, "max": 10_000_000})
    max_matches: int = field(default=500, metadata={"min": 0, "max": 100_000})

    def __post_init__(self) -> None:
        if self.address is not None:
            self.host_port()

    def host_port(self) -> tuple[str, int]:
        """``(host, port)`` of ``address`` (``127.0.0.1`` for a bare port)."""
        if self.address is None:
            raise ValueError("address: no viewer address")
        try:
            return parse_hostport(self.address, default_host="127.0.0.1")
        except ValueError as err:
            raise ValueError(f"address: expected [HOST:]PORT, got {self.address!r}: {err}"
                             ) from None


@dataclass(frozen=True)
class PoseGuardConfig:
    """Is the camera still where the model was trained from? ``refuse``: do not start (and
    withhold poses while the arm is away), ``warn``: log only, ``off``. YAML reads a bare
    ``off`` as false, which is taken to mean ``off``.

    Attributes:
        mode: arm pose check: refuse (do not start, and withhold poses while the arm is
            away), warn (log only) or off.
        tolerance_rad: the largest joint difference from the model's viewing pose.
        check_interval_s: how often the arm's pose is checked while running.
    """

    mode: Literal["refuse", "warn", "off"] | bool = "refuse"
    tolerance_rad: float = field(default=0.05, metadata={"gt": 0.0, "max": 1.0})
    check_interval_s: float = field(default=1.0, metadata={"gt": 0.0})

    def __post_init__(self) -> None:
        if self.mode is False:
            object.__setattr__(self, "mode", "off")
        elif self.mode not in ("refuse", "warn", "off"):
            raise ValueError(f"mode: expected 'refuse', 'warn' or 'off', got {self.mode!r}")


@dataclass(frozen=True)
class RuntimeConfig:
    """The live pose runtime, ``youbotloc run`` (``runtime:``).

    Attributes:
        model: the model file, .pt or .onnx.
        backend: auto, torch or onnxruntime.
        device: auto, cpu or cuda.
        fp16: half precision on the GPU.
        publish_raw: publish the CNN's own poses beside the fused ones.
        watchdog: ping the systemd watchdog while frames arrive.
        status_interval_s: how often the systemd status line is updated.
        overlap: preprocess the next frame on a second thread while the model runs on this
            one.
        stall_timeout_s: no new frame for this long: the loop stops pinging the systemd
            watchdog (restart).
        threads: onnxruntime / torch intra-op threads (0: the library's default).
        camera_offset: where the camera -> base_link offset of a camera-labelled model comes
            from: auto (the model file's T_base_cam, else the config's mount at the viewing
            pose; warns when the frames are not the simulator's but the offset is a simulated
            arm's), model, config (either, explicitly: no warning), or none (publish camera
            poses).
        fusion: :class:`FusionConfig`.
        pose_guard: :class:`PoseGuardConfig`.
        localizer: :class:`LocalizerRuntimeConfig`.
        viewer: :class:`ViewerConfig`.
        events: append the run's events to this JSON-lines file (``events.jsonl``, the
            recorder's format): start and stop, odometry read errors, gaps and recoveries,
            refused odometry and network outputs, filter restarts, localizer and sink
            failures, pose-guard read errors (docs/runtime.md). None: the journal only.
    """

    model: Path = Path("models/model.pt")
    backend: Literal["auto", "torch", "onnxruntime"] = "auto"
    device: Literal["auto", "cpu", "cuda"] = "auto"
    fp16: bool = True
    fusion: FusionConfig = field(default_factory=FusionConfig)
    pose_guard: PoseGuardConfig = field(default_factory=PoseGuardConfig)
    publish_raw: bool = True
    watchdog: bool = True
    status_interval_s: float = field(default=5.0, metadata={"gt": 0.0})
    overlap: bool = True
    stall_timeout_s: float = field(default=10.0, metadata={"gt": 0.0})
    threads: int = field(default=0, metadata={"min": 0, "max": 256})
    localizer: LocalizerRuntimeConfig = field(default_factory=LocalizerRuntimeConfig)
    camera_offset: Literal["auto", "model", "config", "none"] = "auto"
    viewer: ViewerConfig = field(default_factory=ViewerConfig)
    events: Path | None = None
