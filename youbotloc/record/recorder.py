"""``youbotloc record``: run base, arm and camera together and write a session folder.

This module orchestrates the threads; the jobs they do live beside it:
:mod:`~youbotloc.record.drive` (the route and the velocity commands),
:mod:`~youbotloc.record.encode` (the encoder workers), :mod:`~youbotloc.record.meta`
(``session.json`` and the counters), :mod:`~youbotloc.record.gaps` (camera gap records) and
:mod:`~youbotloc.record.clocksync` (the remote clock).

Threads (each one that waits on the clock is a :meth:`VirtualClock.participant`, so a fully
simulated recording runs in virtual time):

* camera: takes every new frame from the driver and puts it on a bounded queue (real time: a
  full queue drops the frame and counts it as ``rec_dropped``; virtual time: it waits, which
  holds the simulated clock until the encoders catch up);
* encoders (``recorder.encode_workers``, not participants): JPEG/PNG encode, write the frame
  file atomically, append its row to ``frames.csv``;
* base and arm: read at ``recorder.base_rate_hz`` / ``arm_rate_hz``, append rows; a failing
  read is logged to ``events.jsonl`` and retried with backoff;
* clock link: measures the remote clock (``youbotloc.timesync``) and logs every measurement;
* drive (optional): sends velocity commands along a route;
* the calling thread: status line, disk probe, periodic fsync, the stop condition.

See :mod:`youbotloc.record.session` for the files.

Over 600 lines, on purpose: what is left here is the threads' shared state (the open files,
the stop flag, the counters, the gap records) and the loops that use it; each job that needs
none of it has moved to the modules above.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import shutil
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from youbotloc.clock import (
    NS_PER_S,
    Clock,
    Rate,
    StampGaps,
    participation,
    s_to_ns,
    sleep_until_or_stop,
)
from youbotloc.config import Config
from youbotloc.config.recorder import usable_fps
from youbotloc.errors import SessionError, UsageError, YoubotlocError
from youbotloc.interfaces import ArmDriver, BaseDriver, Camera, Device
from youbotloc.record import session as fmt
from youbotloc.record.clocksync import ClockLink
from youbotloc.record.drive import (
    DriveLeg,
    check_drive,
    drive_along,
    follows_own_route,
    parse_drive,
)
from youbotloc.record.encode import FrameEncoder, FrameItem
from youbotloc.record.gaps import FALLBACK_TIMEOUT_S, CameraGaps
from youbotloc.record.meta import Counters, end_meta, session_state, start_meta
from youbotloc.record.status import RecordStatus
from youbotloc.registry import DeviceContext, create
from youbotloc.types import BaseSample, JointState, reading_problem
from youbotloc.writers import (
    CsvAppender,
    DiskFullError,
    FileSystem,
    JsonlAppender,
    event_record,
    write_json_atomic,
)

__all__ = ["Devices", "Recorder", "StatusCallback", "record_session"]

log = logging.getLogger(__name__)

RESERVE_FILE = ".reserve"
RESERVE_BYTES = 256 * 1024

StatusCallback = Callable[[RecordStatus], None]


@dataclass
class Devices:
    """The drivers a recording uses (made from the config when not given)."""

    base: BaseDriver | None = None
    arm: ArmDriver | None = None
    camera: Camera | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"base": self.base, "arm": self.arm, "camera": self.camera}


@dataclass
class _Running:
    """What :meth:`Recorder.run` started, for its shut-down: opened devices, device and
    drive threads, encoder workers."""

    opened: list[Device] = field(default_factory=list)
    threads: list[threading.Thread] = field(default_factory=list)
    workers: list[threading.Thread] = field(default_factory=list)


class Recorder:
    """One recording. Use :func:`record_session` unless you need :meth:`request_stop` from
    another thread (signal handlers do).

    Args:
        cfg: the set-up (``recorder:`` section, devices, ``timesync:``).
        ctx: the device context (its clock stamps everything local).
        out_dir: the session folder to create; must not exist (or be empty).
        devices: drivers to use instead of making them from the config.
        fs: the filesystem boundary (tests inject a fake that fills up).
        drive: route legs for the base, or ``None``.
        drive_name: how ``drive`` was asked for (``route``: a simulated base that follows
            ``sim.route`` by itself is left to it).
        status: called about once a second with a :class:`RecordStatus`.
        clock_link: the remote-clock measurer (default from ``cfg.timesync``).
        base, arm: false records without that device (``--no-base``/``--no-arm``). With a
            replay camera, a simulated base and arm are never started: their ground truth
            would not describe the replayed frames.
    """

    def __init__(self, cfg: Config, ctx: DeviceContext, out_dir: str | Path, *,
                 devices: Devices | None = None, fs: FileSystem | None = None,
                 drive: list[DriveLeg] | None = None, status: StatusCallback | None = None,
                 clock_link: ClockLink | None = None, status_interval_s: float = 1.0,
                 drive_name: str = "", base: bool = True, arm: bool = True) -> None:
        self.cfg = cfg
        self.rc = cfg.recorder
        self.ctx = ctx
        self.clock: Clock = ctx.clock
        self.out = Path(out_dir)
        self.fs = fs or FileSystem()
        self.devices = devices
        self.drive = drive
        self.drive_name = drive_name
        self.use_base, self.use_arm = base, arm
        self.status_cb = status
        self.status_interval_s = status_interval_s
        self._clock_link = clock_link
        self._stop = threading.Event()
        self.stop_reason = ""
        self._c = Counters()
        # sized by the camera's rate once it is open (_size_buffers)
        self.queue_capacity = self.rc.queue_size(None)
        self._queue: queue.Queue[FrameItem | None] = queue.Queue(maxsize=self.queue_capacity)
        self._encoder = FrameEncoder(
            self.rc, self.out, self.fs, self._queue, self._c,
            lambda row: self._write("frames", row), self.request_stop,
            lambda: self._stop.is_set() and self.stop_reason == "disk_full")
        self._errors: list[BaseException] = []
        self._app: dict[str, Any] = {}
        self.meta: dict[str, Any] = {}
        self._t0 = 0
        self._last_status: tuple[int, int] = (0, 0)
        self._joint_q: list[list[float]] = []
        self._described: Devices | None = None
        self._link: ClockLink | None = None  # made when the recording starts
        self._gaps = {name: StampGaps(self.rc.stream_gap_s) for name in ("base", "arm")}

    @property
    def link(self) -> ClockLink:
        """The remote-clock measurer of the recording that runs (made by :meth:`run`)."""
        if self._link is None:
            raise SessionError("the recording has not started: no clock link yet")
        return self._link

    # -- control -------------------------------------------------------------------------
    def request_stop(self, reason: str = "stopped") -> None:
        """Ask the recording to finish cleanly (thread- and signal-safe)."""
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # -- setup ---------------------------------------------------------------------------
    def _prepare_folder(self) -> None:
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise SessionError(f"{self.out}: already exists; refusing to overwrite a session "
                               "(choose another --out)")
        parent = self.out.parent
        for old in fmt.unfinished_sessions(parent) if parent.is_dir() else []:
            log.warning("session %s is unfinished (its recorder was killed or is still "
                        "running); it can still be built with 'youbotloc dataset build'", old)
        existed = self.out.is_dir()
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise SessionError(f"{self.out}: cannot create the session folder: "
                               f"{err.strerror or err}") from err
        try:
            free = self.fs.free_bytes(self.out)
            need = int(self.rc.min_free_disk_mb * 1024 * 1024)
            if free < need:
                raise SessionError(f"{self.out}: only {free / 2**20:.0f} MB free, the recorder "
                                   f"needs recorder.min_free_disk_mb = "
                                   f"{self.rc.min_free_disk_mb:g}")
            (self.out / fmt.FRAMES_DIR).mkdir()
            # space held back so the final session.json can be written on a full disk
            self.fs.write_file(self.out / RESERVE_FILE, b"\0" * RESERVE_BYTES)
            (self.out / fmt.MARKER_FILE).write_text(
                f"recording since host_mono {self.clock.now_ns()} pid {os.getpid()}\n")
        except (OSError, SessionError) as err:
            # leave nothing half-made behind: no RECORDING marker, no .reserve (a failed write
            # of it leaves no temporary: atomic_path removes its own)
            for name in (fmt.MARKER_FILE, RESERVE_FILE):
                with contextlib.suppress(OSError):
                    (self.out / name).unlink()
            with contextlib.suppress(OSError):
                (self.out / fmt.FRAMES_DIR).rmdir()
            if not existed:
                with contextlib.suppress(OSError):
                    self.out.rmdir()
            if isinstance(err, SessionError):
                raise
            raise SessionError(f"{self.out}: cannot write the session: "
                               f"{err.strerror or err}") from err

    def _open_files(self, with_gt: bool) -> None:
        o, fs = self.out, self.fs
        self._app["frames"] = CsvAppender(fs, o / fmt.FRAMES_FILE, fmt.FRAME_COLUMNS)
        self._app["base"] = CsvAppender(fs, o / fmt.BASE_FILE, fmt.BASE_COLUMNS)
        self._app["joints"] = CsvAppender(fs, o / fmt.JOINTS_FILE, fmt.JOINT_COLUMNS)
        if with_gt:
            self._app["gt"] = CsvAppender(fs, o / fmt.GROUND_TRUTH_FILE,
                                          fmt.GROUND_TRUTH_COLUMNS)
        self._app["clock"] = JsonlAppender(fs, o / fmt.CLOCK_FILE)
        self._app["events"] = JsonlAppender(fs, o / fmt.EVENTS_FILE)

    def event(self, kind: str, message: str, **extra: Any) -> None:
        """Note something in ``events.jsonl`` (and the log)."""
        level = (logging.WARNING if kind in ("error", "disk_full", "gap", "camera_disconnected",
                                             "camera_reconnect_failed", "base_gap", "arm_gap")
                 else logging.INFO)
        log.log(level, "%s: %s", kind, message)
        app = self._app.get("events")
        if app is None:
            return
        try:
            app.write(event_record(self.clock, kind, message, **extra))
        except DiskFullError:
            self.request_stop("disk_full")
        except YoubotlocError as err:
            log.warning("cannot write event: %s", err)

    def _write(self, name: str, row: Sequence[Any]) -> None:
        try:
            self._app[name].write(row)
        except DiskFullError:
            self.request_stop("disk_full")
            raise

    # -- threads -------------------------------------------------------------------------
    def _guard(self, name: str, body: Callable[[], None], participate: bool = True) -> None:
        cm = participation(self.clock) if participate else contextlib.nullcontext()
        try:
            with cm:
                body()
        except DiskFullError:
            self.request_stop("disk_full")
        except BaseException as err:
            log.debug("%s thread failed", name, exc_info=True)
            self._errors.append(err)
            self.event("error", f"{name}: {err}")
            self.request_stop("error")

    def _camera_loop(self, cam: Camera) -> None:
        last = -1
        idx = 0
        gaps = CameraGaps(cam.reports_events, self.clock, self.event)
        virtual = self.clock.is_virtual
        while not self._stop.is_set():
            self._camera_events(cam, gaps)
            f = cam.next_frame(FALLBACK_TIMEOUT_S, after=last)  # every frame, in order
            if f is None:
                if cam.finished:  # a finite source (replay) has ended
                    self._camera_events(cam, gaps)
                    self.event("camera_end", "the camera source ended; recording stops",
                               frames=idx)
                    self.request_stop("camera_end")
                    return
                gaps.no_frame()
                continue
            self._camera_events(cam, gaps)  # a reconnect before this frame is noted first
            gaps.frame(f)
            last = f.seq
            st = cam.stats
            item = FrameItem(idx, f, st.new, st.duplicate, st.dropped, self._c.rec_dropped)
            if virtual:
                while not self._stop.is_set():
                    try:
                        self._queue.put(item, timeout=0.05)
                        break
                    except queue.Full:
                        continue
                else:
                    break
            else:
                try:
                    self._queue.put_nowait(item)
                except queue.Full:
                    with self._c.lock:
                        self._c.rec_dropped += 1
                    if self._c.rec_dropped in (1, 10, 100) or self._c.rec_dropped % 1000 == 0:
                        self.event("rec_drop", "encode queue full, frame dropped",
                                   total=self._c.rec_dropped)
                    continue
            idx += 1

    def _camera_events(self, cam: Camera, gaps: CameraGaps) -> None:
        """The camera's own events (disconnected, reconnect_failed, reconnected, stamp
        fallbacks) into ``events.jsonl``, as ``camera_<kind>``; a disconnect also opens a
        ``gap`` (:mod:`youbotloc.record.gaps`)."""
        for ev in cam.pop_events():
            if ev.kind == "end":  # the recorder's own camera_end event says it, once
                continue
            kind, message, extra = ev.as_event()
            self.event(kind, message, **extra)
            gaps.camera_event(ev.kind, ev.t_ns, ev.detail)

    def _to_local(self, t_ns: int, clock: str) -> int:
        if clock == self.clock.name:
            return t_ns
        return self.link.to_local(t_ns)

    def _poll_loop(self, name: str, hz: float, read: Callable[[], None]) -> None:
        rate = Rate(self.clock, hz)
        failures = 0
        while not self._stop.is_set():
            try:
                read()
                if failures:
                    self.event("reconnect", f"{name} reads again after {failures} failure(s)")
                failures = 0
            except DiskFullError:
                raise
            except YoubotlocError as err:
                failures += 1
                if failures in (1, 10) or failures % 100 == 0:
                    self.event("error", f"{name} read failed ({failures}x): {err}")
                self.clock.sleep(min(2.0, 0.05 * 2 ** min(failures, 6)))
                continue
            rate.sleep()

    def _refused(self, what: str, values: Iterable[float]) -> bool:
        """The number gate for one reading: True (counted by reason, noted in events at the
        1st, 10th, 100th... time) when it holds a non-finite or absurd number."""
        reason = reading_problem(values)
        if reason is None:
            return False
        key = f"{what} {reason}"
        with self._c.lock:
            n = self._c.rejected[key] = self._c.rejected.get(key, 0) + 1
        if n in (1, 10, 100) or n % 1000 == 0:
            self.event("rejected", f"{what} reading refused: {reason} ({n} so far)",
                       what=what, reason=reason, count=n)
        return True

    def _stream_gap(self, name: str, t_ns: int, clock: str) -> None:
        """A ``base_gap`` / ``arm_gap`` event when this sample ends a silence of its stream
        (stamps further apart than ``recorder.stream_gap_s``, measured on their own clock)."""
        gap = self._gaps[name].step(t_ns)
        if gap is None:
            return
        before, after = gap
        gap_s = (after - before) / NS_PER_S
        self.event(f"{name}_gap", f"no {name} sample for {gap_s:.3f} s (by the {clock} stamps "
                   "either side)", gap_s=gap_s, before_t_ns=before, after_t_ns=after,
                   sample_clock=clock)

    def _read_base(self, base: BaseDriver) -> None:
        s: BaseSample = base.read()
        w, o = s.wheels, s.odometry
        if self._refused("base", (*w.angle_rad, *w.velocity_rad_s, o.x, o.y, o.yaw, o.vx, o.vy,
                                  o.wz)):
            return
        self._stream_gap("base", w.t_ns, w.clock)
        t_read = self.clock.now_ns()
        self._write("base", [w.t_ns, w.clock, self._to_local(w.t_ns, w.clock), t_read,
                             *w.ticks, *(f"{v:.9g}" for v in w.angle_rad),
                             *(f"{v:.9g}" for v in w.velocity_rad_s), *w.error_flags,
                             f"{o.x:.9g}", f"{o.y:.9g}", f"{o.yaw:.9g}",
                             f"{o.vx:.6g}", f"{o.vy:.6g}", f"{o.wz:.6g}"])
        with self._c.lock:
            self._c.base += 1
        if (s.ground_truth is not None and "gt" in self._app
                and not self._refused("ground_truth", (s.ground_truth.x, s.ground_truth.y,
                                                       s.ground_truth.yaw))):
            g = s.ground_truth
            t = s.ground_truth_t_ns if s.ground_truth_t_ns is not None else w.t_ns
            clk = s.ground_truth_clock or w.clock
            self._write("gt", [t, clk, f"{g.x:.9g}", f"{g.y:.9g}", f"{g.yaw:.9g}"])
            with self._c.lock:
                self._c.gt += 1

    def _read_arm(self, arm: ArmDriver) -> None:
        j: JointState = arm.read()
        if self._refused("arm", (*j.position_rad, *j.velocity_rad_s)):
            return
        self._stream_gap("arm", j.t_ns, j.clock)
        q = list(j.position_rad) + [0.0] * (5 - len(j.position_rad))
        v = list(j.velocity_rad_s) + [0.0] * (5 - len(j.velocity_rad_s))
        self._write("joints", [j.t_ns, j.clock, self._to_local(j.t_ns, j.clock),
                               *(f"{x:.9g}" for x in q[:5]), *(f"{x:.6g}" for x in v[:5]),
                               int(j.calibrated)])
        with self._c.lock:
            self._c.joints += 1
        self._joint_q.append(q[:5])
        if len(self._joint_q) > 4096:
            del self._joint_q[:2048]

    # -- main ----------------------------------------------------------------------------
    def wanted(self) -> tuple[bool, bool]:
        """Whether the recording uses a base and an arm (see the ``base``/``arm`` args)."""
        base, arm = self.use_base, self.use_arm
        d = self.devices or Devices()
        if self.cfg.camera.plugin == "replay" and d.camera is None:
            if base and d.base is None and self.cfg.base.plugin == "sim":
                log.info("replay camera: the simulated base is not started (its poses would "
                         "not describe the replayed frames)")
                base = False
            if arm and d.arm is None and self.cfg.arm.plugin == "sim":
                log.info("replay camera: the simulated arm is not started")
                arm = False
        return base, arm

    def _make_devices(self) -> Devices:
        d = self.devices or Devices()
        use_base, use_arm = self.wanted()
        return Devices(
            base=None if not use_base else d.base if d.base is not None
            else create("base", self.cfg.base, self.ctx),
            arm=None if not use_arm else d.arm if d.arm is not None
            else create("arm", self.cfg.arm, self.ctx),
            camera=d.camera if d.camera is not None else create("camera", self.cfg.camera,
                                                                 self.ctx))

    def _start_meta(self, dev: Devices) -> dict[str, Any]:
        self._described = dev  # their link statistics go into the session at the end too
        q = None
        if dev.arm is not None:
            try:
                q = [float(v) for v in dev.arm.read().position_rad][:5]
            except YoubotlocError as err:
                self.event("error", f"arm not readable at start: {err}")
        return start_meta(self.cfg, self.out, self.clock, dev.as_dict(), q, self.drive)

    def status(self) -> RecordStatus:
        """The current :class:`RecordStatus`."""
        now = self.clock.now_ns()
        with self._c.lock:
            frames, rec, cam, base, joints, nbytes = (self._c.frames, self._c.rec_dropped,
                                                       self._c.cam_dropped, self._c.base,
                                                       self._c.joints, self._c.bytes)
            refused = sum(self._c.rejected.values())
        t0, f0 = self._last_status
        fps = (frames - f0) / ((now - t0) / NS_PER_S) if now > t0 else 0.0
        self._last_status = (now, frames)
        try:
            free = self.fs.free_bytes(self.out)
        except OSError:
            free = 0
        csv_bytes = sum(a.bytes for a in self._app.values())
        return RecordStatus((now - self._t0) / NS_PER_S, frames, fps, cam, rec,
                            self._queue.qsize(), base, joints, self.link.offset_ms,
                            nbytes + csv_bytes, free, refused)

    def run(self, duration_s: float | None = None) -> Path:
        """Record until ``duration_s`` passes on the clock or :meth:`request_stop`.

        Returns the session folder. Raises :class:`SessionError` before anything is recorded
        (folder exists, disk too full); errors during recording stop it cleanly, are noted in
        ``events.jsonl`` and ``session.json``, and are re-raised after the files are closed.
        """
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
            raise UsageError(f"--duration must be a positive number of seconds, got "
                             f"{duration_s!r}")
        dev = self._make_devices()
        check_drive(self.drive, dev.base)
        self._prepare_folder()
        running = _Running()
        self._joint_q = []
        # the calling thread takes part in virtual time from the start, so threads spawned
        # one after the other all begin at the same simulated instant
        part = contextlib.ExitStack()
        part.enter_context(participation(self.clock))
        try:
            self._link = self._make_link(dev)
            self._start(dev, running, duration_s)
            self._spawn_threads(dev, running)
            self._main_loop(duration_s)
        finally:
            self._shut_down(running, part)
        if self._errors and self.stop_reason == "error":
            first = self._errors[0]
            if isinstance(first, YoubotlocError):
                raise first
            raise SessionError(f"recording stopped by an error: {first}") from first
        return self.out

    def _make_link(self, dev: Devices) -> ClockLink:
        """The remote-clock measurer: the one given, else from ``timesync:``; none to measure
        for a camera-only recording (no youBot PC stamps to correct)."""
        if self._clock_link is None and dev.base is None and dev.arm is None:
            ts = self.cfg.timesync
            return ClockLink(None, self.clock, ts.interval_s, ts.burst)
        return self._clock_link or ClockLink.from_config(self.cfg, self.ctx)

    def _start(self, dev: Devices, running: _Running, duration_s: float | None) -> None:
        """Open the devices (noted in ``running`` for the shut-down), take the base's first
        sample, open the files and write the starting ``session.json``."""
        for d in (dev.base, dev.arm, dev.camera):
            if d is not None:
                d.open()
                running.opened.append(d)
        if dev.base is not None:
            first_sample(dev.base)
        self._size_buffers(dev.camera)
        self._open_files(with_gt=dev.base is not None)
        self.link.attach(self._app["clock"], self.event, lambda: self.request_stop("disk_full"))
        self.meta = self._start_meta(dev)
        write_json_atomic(self.out / fmt.META_FILE, self.meta, self.fs)
        self._t0 = self.clock.now_ns()
        self._last_status = (self._t0, 0)
        self.event("start", "recording started", duration_s=duration_s)

    def _size_buffers(self, camera: Camera | None) -> None:
        """Size the encode queue (``recorder.queue_s`` of frames, or ``queue_frames``) and the
        frames the camera holds for the camera loop (``recorder.camera_hold_s``) by the opened
        camera's negotiated rate, before any frame is queued."""
        if camera is None:
            return
        fps = camera.describe().get("fps")  # the session's metadata describes it next
        size = self.rc.queue_size(fps)
        # set before the worker and camera threads start; Queue reads it under its own lock
        self._queue.maxsize = size
        self.queue_capacity = size
        hold = self.rc.camera_hold(fps)
        camera.hold(hold)
        rate = usable_fps(fps)
        log.info("encode queue: %d frames (%s); the camera holds %d", size,
                 "recorder.queue_frames" if self.rc.queue_frames is not None
                 else "the camera reports no frame rate" if rate is None
                 else f"recorder.queue_s = {self.rc.queue_s:g} s at {rate:g} fps", hold)

    def _spawn_threads(self, dev: Devices, running: _Running) -> None:
        """The encoder workers, the clock link, and a thread per device (and the drive)."""
        for i in range(self.rc.encode_workers):
            th = threading.Thread(target=self._guard, args=(f"encode{i}", self._encoder.loop,
                                                             False),
                                  name=f"rec-encode{i}", daemon=True)
            running.workers.append(th)
            th.start()
        self.link.start()

        def spawn(name: str, fn: Callable[[], None]) -> None:
            th = threading.Thread(target=self._guard, args=(name, fn, True),
                                  name=f"rec-{name}", daemon=True)
            running.threads.append(th)
            th.start()

        cam, base, arm = dev.camera, dev.base, dev.arm
        if cam is not None:
            spawn("camera", lambda: self._camera_loop(cam))
        if base is not None:
            spawn("base", lambda: self._poll_loop("base", self.rc.base_rate_hz,
                                                  lambda: self._read_base(base)))
            if self.drive and self.drive_name == "route" and follows_own_route(base):
                self.event("drive", "the base follows its own route (sim.route); no "
                           "velocity commands sent")
            elif self.drive:
                legs = self.drive
                spawn("drive", lambda: drive_along(base, legs, self.clock, self._stop,
                                                   self.event))
        if arm is not None:
            spawn("arm", lambda: self._poll_loop("arm", self.rc.arm_rate_hz,
                                                 lambda: self._read_arm(arm)))

    def _shut_down(self, running: _Running, part: contextlib.ExitStack) -> None:
        """Stop everything :meth:`run` started, in order, whatever stage it reached, and
        finish the session's files."""
        self.request_stop(self.stop_reason or "stopped")
        if self._link is not None:
            self._link.halt()
        part.close()  # sleepers must see the stop: time may jump freely now
        for th in running.threads:
            th.join(timeout=10.0)
        if self._link is not None:
            self._link.stop()
        self._encoder.stop_workers(running.workers)
        for d in reversed(running.opened):
            try:
                d.close()
            except Exception as err:
                log.warning("closing %s failed: %s", type(d).__name__, err)
        self._finish()

    def _main_loop(self, duration_s: float | None) -> None:
        end = None if duration_s is None else self._t0 + s_to_ns(duration_s)
        step = s_to_ns(min(self.status_interval_s, self.rc.fsync_interval_s))
        stop_free = int(self.rc.stop_free_disk_mb * 1024 * 1024)
        next_status = self._t0 + s_to_ns(self.status_interval_s)
        while not self._stop.is_set():
            now = self.clock.now_ns()
            if end is not None and now >= end:
                self.request_stop("duration")
                break
            wake = now + step if end is None else min(now + step, end)
            sleep_until_or_stop(self.clock, wake, self._stop)
            for a in list(self._app.values()):
                a.sync()
            try:
                free = self.fs.free_bytes(self.out)
            except OSError:
                free = stop_free + 1
            if free < stop_free:
                self.event("disk_full", f"only {free / 2**20:.0f} MB free "
                           f"(recorder.stop_free_disk_mb = {self.rc.stop_free_disk_mb:g})")
                self.request_stop("disk_full")
                break
            if self.clock.now_ns() >= next_status:
                next_status += s_to_ns(self.status_interval_s)
                if self.status_cb is not None:
                    self.status_cb(self.status())

    def _finish(self) -> None:
        reason = self.stop_reason or "stopped"
        counts = self._c.counts()
        if "events" in self._app:
            self.event("stop", f"recording stopped ({reason})", **counts)
        for a in self._app.values():
            a.close()
        self.fs.remove(self.out / RESERVE_FILE)
        if not self.meta:  # failed before recording began: leave no half-made session behind
            shutil.rmtree(self.out, ignore_errors=True)
            return
        link = self._link
        end_meta(self.meta, stop_reason=reason, counts=counts, joint_q=self._joint_q,
                 devices=None if self._described is None else self._described.as_dict(),
                 offset_ms=link.offset_ms if link is not None else None, clock=self.clock)
        try:
            write_json_atomic(self.out / fmt.META_FILE, self.meta, self.fs)
        except SessionError as err:
            log.error("could not write the final session.json (%s); the session reads as "
                      "unfinished but every frame written is kept", err)
            return
        with contextlib.suppress(FileNotFoundError):
            (self.out / fmt.MARKER_FILE).unlink()
        log.info("session %s: %s, %d frames (%d dropped by the camera, %d by the recorder)",
                 self.out, session_state(reason), counts["frames"], counts["cam_dropped"],
                 counts["rec_dropped"])


#: reads of the base tried before a recording starts
FIRST_READS = 3


def first_sample(base: BaseDriver) -> None:
    """Read the base before the recording starts (up to :data:`FIRST_READS` times, each
    within the driver's own timeout), so a base that gives nothing (a shim with another key,
    a full shim, a cable out) refuses the recording with the driver's reason instead of
    recording a session without a single base sample.

    Raises:
        SessionError: no read succeeded; the message carries the last reason.
    """
    err: YoubotlocError | None = None
    for _ in range(FIRST_READS):
        try:
            base.read()
            return
        except YoubotlocError as e:
            err = e
    raise SessionError(f"the base gives no sample, so the recording did not start: {err} "
                       "(--no-base records without it)") from err


def record_session(cfg: Config, ctx: DeviceContext, out_dir: str | Path,
                   duration_s: float | None, drive: str | Sequence[DriveLeg] | None = "none",
                   status: StatusCallback | None = None, *, devices: Devices | None = None,
                   fs: FileSystem | None = None, clock_link: ClockLink | None = None,
                   stop: threading.Event | None = None, base: bool = True,
                   arm: bool = True) -> Path:
    """Record one session and return its folder.

    Args:
        cfg: the set-up.
        ctx: device context (:meth:`youbotloc.registry.DeviceContext.for_config`).
        out_dir: the new session folder (refused if it exists and is not empty).
        duration_s: seconds on ``ctx.clock``, or ``None`` until ``stop`` is set.
        drive: ``"none"``, ``"route"``, ``"vel:VX,VY,WZ"`` or a list of legs.
        status: called about once a second with a :class:`RecordStatus`.
        devices: drivers to use instead of creating them from the config.
        fs: filesystem boundary (tests).
        clock_link: remote-clock measurer (default from ``cfg.timesync``).
        stop: an event that ends the recording cleanly when set (signal handlers).
        base, arm: false records without that device (see :class:`Recorder`).
    """
    rec = Recorder(cfg, ctx, out_dir, devices=devices, fs=fs, drive=parse_drive(drive, cfg),
                   status=status, clock_link=clock_link,
                   drive_name=drive if isinstance(drive, str) else "legs", base=base, arm=arm)
    if stop is not None:
        def watch() -> None:
            while not rec.stopping:
                if stop.wait(0.05):
                    rec.request_stop("stopped")
                    return
        threading.Thread(target=watch, name="rec-stopwatch", daemon=True).start()
    return rec.run(duration_s)
