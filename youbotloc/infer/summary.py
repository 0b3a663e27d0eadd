"""What a live run did: the :class:`RunSummary` counters, the systemd STATUS line, and the
state the runtime's threads share (counters under one lock, the stop event, the first error).
"""

from __future__ import annotations

import dataclasses
import threading
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from youbotloc.infer.fusion import OdomFusion
    from youbotloc.interfaces import PoseSink


@dataclass
class RunSummary:
    """What a run did. Latencies are capture-to-publication, in milliseconds."""

    poses: int = 0               # raw CNN poses computed
    fused: int = 0               # fused poses published
    geometric_attempts: int = 0  # frames the geometric localizer ran on
    geometric: int = 0           # geometric fixes accepted by the localizer, fresh and finite
    geometric_fused: int = 0     # of those, taken by the fusion
    geometric_skipped: int = 0   # frames the localizer never took (it was busy: newest only)
    #: geometric fixes that gave no pose, by reason: the localizer's (GeometricFix.reason),
    #: stale_age (captured longer ago than localizer.max_fix_age_s), localizer_error (it
    #: raised on the frame), and the fusion's
    #: (gate, out_of_order, non_finite, ...)
    geometric_rejected: dict[str, int] = field(default_factory=dict)
    cnn_rejected: dict[str, int] = field(default_factory=dict)       # by the fusion, by reason
    odometry_rejected: dict[str, int] = field(default_factory=dict)  # by the fusion, by reason
    filter_resets: int = 0       # the fusion state went non-finite and restarted
    #: silences of the odometry longer than fusion.odometry_gap_s (a dropped base link),
    #: and the longest, by the base's stamps
    odometry_gaps: int = 0
    odometry_gap_max_s: float = 0.0
    geometric_rate_hz: float = 0.0
    #: wall-clock compute per call (time.perf_counter), also under a virtual clock
    cnn_compute_ms_mean: float = 0.0
    geometric_compute_ms_mean: float = 0.0
    geometric_compute_ms_p95: float = 0.0
    frames_seen: int = 0         # frames taken from the camera
    dropped_stale: int = 0       # frames never processed because newer ones came first
    camera_dropped: int = 0      # frames the camera driver itself lost
    rejected_fixes: int = 0      # CNN fixes the fusion gate refused
    guard_blocked: int = 0       # poses withheld because the arm left the viewing pose
    sink_dropped: int = 0        # poses a slow sink replaced by newer ones
    seconds: float = 0.0         # run time on the runtime's clock
    wall_seconds: float = 0.0
    fps: float = 0.0             # CNN poses per second (runtime clock)
    latency_mean_ms: float = 0.0
    latency_p50_ms: float = 0.0
    latency_p95_ms: float = 0.0
    latency_max_ms: float = 0.0
    backend: str = ""
    model_sha256: str = ""       # SHA-256 of the model file (RuntimeModel.sha256)
    stop_reason: str = ""
    #: the most recent latencies (percentiles come from these; bounded for a long-running service)
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000),
                                       repr=False)
    _lat_sum: float = field(default=0.0, repr=False)
    _cnn_ms_sum: float = field(default=0.0, repr=False)
    geometric_compute_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000),
                                               repr=False)

    def add_latency(self, ms: float) -> None:
        self.latencies_ms.append(ms)
        self._lat_sum += ms
        self.latency_max_ms = max(self.latency_max_ms, ms)

    def add_cnn_pose(self, latency_ms: float, compute_ms: float) -> None:
        """Count one raw CNN pose."""
        self.poses += 1
        self.add_latency(latency_ms)
        self._cnn_ms_sum += compute_ms

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("latencies_ms", "_lat_sum", "_cnn_ms_sum",
                                  "geometric_compute_ms")}

    @property
    def cnn_compute_ms_so_far(self) -> float:
        """The mean wall-clock compute of the CNN poses so far (``cnn_compute_ms_mean`` once
        the run is finished)."""
        return self._cnn_ms_sum / self.poses if self.poses else 0.0

    @property
    def clock_stood_still(self) -> bool:
        """Every capture-to-publication latency was exactly zero: the runtime's clock did not
        move while the network ran, as under a virtual clock (the simulated robot), where
        latency says nothing and the wall-clock compute time is the figure to show."""
        return self.poses > 0 and self.latency_max_ms == 0.0

    def timing_text(self) -> str:
        """``latency 12.0 ms mean / 15.1 ms p95, compute 9.8 ms per pose``, or under a
        clock that stood still ``compute 26.2 ms per pose (wall clock; the runtime's clock is
        virtual)``."""
        compute = f"compute {self.cnn_compute_ms_so_far:.1f} ms per pose"
        if self.clock_stood_still:
            return f"{compute} (wall clock; the runtime's clock is virtual)"
        return (f"latency {self.latency_mean_ms:.1f} ms mean / {self.latency_p95_ms:.1f} ms "
                f"p95, {compute}")

    def line(self) -> str:
        return (f"{self.poses} poses in {self.seconds:.1f} s ({self.fps:.1f} fps), "
                f"{self.timing_text()}, "
                f"{self.dropped_stale} stale frames dropped, {self.fused} fused, "
                f"{self.rejected_fixes} fixes rejected"
                + (f", {self.geometric_line()}" if self.geometric_attempts else ""))

    def geometric_line(self) -> str:
        """``geometric 4.1/s: 30 of 41 fused, rejected too_few_inliers 6, stale_age 1``."""
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.geometric_rejected.items()))
        return (f"geometric {self.geometric_rate_hz:.1f}/s: {self.geometric_fused} of "
                f"{self.geometric_attempts} fused" + (f", rejected {rej}" if rej else ""))

    def finish(self, *, camera_dropped: int, fusion: OdomFusion | None,
               cnn_counts: Mapping[str, int], geometric_counts: Mapping[str, int],
               sinks: Sequence[PoseSink]) -> None:
        """Fill in the figures derived at the end of a run (means, percentiles, rates, the
        fusion's refusals by reason)."""
        lat = np.asarray(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        self.latency_mean_ms = self._lat_sum / self.poses if self.poses else 0.0
        self.latency_p50_ms = float(np.percentile(lat, 50))
        self.latency_p95_ms = float(np.percentile(lat, 95))
        self.fps = self.poses / self.seconds if self.seconds > 0 else 0.0
        self.camera_dropped = camera_dropped
        if fusion is not None:
            self.rejected_fixes = fusion.rejected
            odo, fixes = fusion.refusals()
            self.cnn_rejected = dict(Counter(fixes.get("cnn", {})) + Counter(cnn_counts))
            self.odometry_rejected = odo
            self.filter_resets = fusion.resets
        else:
            self.cnn_rejected = dict(cnn_counts)
        self.geometric_rejected = dict(geometric_counts)
        geo_ms = np.asarray(self.geometric_compute_ms)
        self.cnn_compute_ms_mean = self._cnn_ms_sum / self.poses if self.poses else 0.0
        if geo_ms.size:
            self.geometric_compute_ms_mean = float(geo_ms.mean())
            self.geometric_compute_ms_p95 = float(np.percentile(geo_ms, 95))
        self.geometric_rate_hz = (self.geometric_attempts / self.seconds if self.seconds > 0
                                  else 0.0)
        self.sink_dropped = sum(int(getattr(k, "dropped", 0)) for k in sinks)


class StatusLine:
    """The systemd STATUS text of one window (``31.2 fps, latency 12.0 ms (p95 15.1), ...``).

    Geometric rates are per window: the counts at the previous line are kept here.
    """

    def __init__(self) -> None:
        self._geo_prev = (0, 0)  # (attempts, fused) at the last line

    def text(self, s: RunSummary, window: Sequence[float], window_s: float, *,
             model_hash: str, fusion: OdomFusion | None, cnn_counts: Mapping[str, int],
             geometric: tuple[int, int, Mapping[str, int]] | None, withheld: bool) -> str:
        """``window``: the latencies (ms) of the CNN poses of the last ``window_s`` seconds;
        ``geometric``: (attempts, fused, rejected by reason) so far, ``None`` without a
        localizer."""
        fps = len(window) / window_s if window_s > 0 else 0.0
        lat = float(np.mean(window)) if window else 0.0
        p95 = float(np.percentile(window, 95)) if window else 0.0
        if window and max(window) == 0.0:  # the clock stood still (virtual): say the compute
            timing = f"compute {s.cnn_compute_ms_so_far:.1f} ms per pose (wall clock)"
        else:
            timing = f"latency {lat:.1f} ms (p95 {p95:.1f})"
        txt = (f"{fps:.1f} fps, {timing}, {s.dropped_stale} stale dropped, model {model_hash}")
        if fusion is not None:
            txt += f", fusion {'on' if fusion.initialized else 'waiting'}, " \
                   f"{s.rejected_fixes} fixes rejected"
            bad = sum(fusion.refusals()[0].values())
            if bad:
                txt += f", {bad} odometry samples refused"
            if fusion.resets:
                txt += f", {fusion.resets} filter resets"
        if cnn_counts:
            txt += (f", {sum(cnn_counts.values())} CNN outputs refused ("
                    + ", ".join(f"{k} {v}" for k, v in sorted(cnn_counts.items())) + ")")
        if geometric is not None:
            att, fused, rej = geometric
            a0, f0 = self._geo_prev
            self._geo_prev = (att, fused)
            rate = (att - a0) / window_s if window_s > 0 else 0.0
            txt += f", geometric {rate:.1f}/s ({fused - f0} fused"
            if rej:
                txt += ", rejected " + ", ".join(f"{k} {v}" for k, v in sorted(rej.items()))
            txt += ")"
        if withheld:
            txt += ", ARM OFF VIEWING POSE: poses withheld"
        return txt


@dataclass
class RunState:
    """What the runtime's threads share: the summary (its counters under :attr:`lock`), the
    stop event, and the errors that ended a thread (the first is raised by the run)."""

    summary: RunSummary
    stop_event: threading.Event
    lock: threading.Lock = field(default_factory=threading.Lock)
    errors: list[BaseException] = field(default_factory=list)
    #: threads started with :meth:`start_thread` (they stop on :attr:`stop_event`)
    threads: int = 0

    def fail(self, err: BaseException) -> None:
        """A thread ended on ``err``: keep it and stop the run."""
        self.errors.append(err)
        self.stop_event.set()

    def start_thread(self, stack: ExitStack, target: Callable[[], None], name: str,
                     on_stop: Callable[[], None] | None = None) -> None:
        """Start a daemon thread that the stack stops (stop event, then ``on_stop``) and
        joins on the way out."""
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self.threads += 1
        stack.callback(t.join, 5.0)
        if on_stop is not None:
            stack.callback(on_stop)
        stack.callback(self.stop_event.set)  # LIFO: runs before the join
