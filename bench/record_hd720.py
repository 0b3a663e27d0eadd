"""Benchmark: record both 1280x720 eyes of a ZED at 60 fps through the V4L2 driver, for minutes.

The camera is the V4L2 fake of the tests (``tests/fakes/cv2_capture.py``: a ZED on a fake
``cv2.VideoCapture``, raw YUYV 2560x720 side-by-side buffers with ``CLOCK_MONOTONIC`` buffer
times, 2 V4L2 buffers, frames lost when both are full), serving camera-like images. The real
driver runs on top of it (``youbotloc.drivers.camera.v4l2``: split, YUYV->BGR of both eyes),
then the real recorder (``youbotloc.record``: encode queue, ``recorder.encode_workers``
encoders, atomic frame writes, ``frames.csv``), with a 100 Hz base and a 10 Hz arm, in real
time, into a real session folder. Source rate: 60 side-by-side frames = 120 eye images per
second.

Printed: the baseline measured first in the same run (encode + write of the same eye images on
1 thread and on ``encode_workers`` threads, nothing else running: the machine's capacity as a
ratio to the 120 eye images per second), then every ``--every`` seconds and at the end: frames
written, frames the recorder dropped (encode queue full), frames the camera side lost (V4L2
buffers full: the capture thread was late) and skipped (replaced before the recorder took
them), the queue's peak, resident memory (RSS), the process's CPU in cores, the encode rate
(eye images per second, and its ratio to 120), and the CPU time of each thread.

    python bench/record_hd720.py [--seconds 600] [--quality 90] [--encode-workers 2]
                                 [--right-every 1] [--queue-s 1 | --queue-frames 64]
                                 [--camera-hold-s 0.1] [--frame-writeback early|kernel]
                                 [--trace-memory N]

A 10-minute run writes about 20 GB (deleted at the end; ``--dir`` picks the disk).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import ThreadCpu, process_cpu_s
from bench.recorder import BenchArm, BenchBase, frame_pool, raw_throughput, rss_mb
from tests.fakes.cv2_capture import HD720, SAMPLE_CONF, FakeZed, plug_zed
from youbotloc.cli.record import RENAMED
from youbotloc.clock import MonotonicClock
from youbotloc.config import RecorderConfig, default_config, parse_mapping
from youbotloc.config.flags import add_section_flags, apply_flags
from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
from youbotloc.errors import ConfigError
from youbotloc.record.clocksync import ClockLink
from youbotloc.record.recorder import Devices, record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext

FPS = 60
#: the recorder: keys this benchmark takes as flags (the rest are the defaults)
RECORDER_KEYS = ("image_format", "jpeg_quality", "encode_workers", "queue_s", "queue_frames",
                 "camera_hold_s", "frame_writeback")
EYE = (HD720[0] // 2, HD720[1])


def sbs_pool(n: int) -> list[np.ndarray]:
    """Side-by-side 2560x720 images: a scene and the same scene 12 px over (a disparity)."""
    return [np.ascontiguousarray(np.hstack([e, np.roll(e, -12, axis=1)]))
            for e in frame_pool(n, seed=1, size=EYE)]


@dataclasses.dataclass
class Sample:
    t_s: float
    frames: int
    rec_dropped: int
    cam_dropped: int
    cam_skipped: int
    queue: int
    rss_mb: float
    cpu_s: float
    dirty_mb: float
    io_full_s: float
    mem_full_s: float


def meminfo_mb(*keys: str) -> float:
    """The sum of ``/proc/meminfo`` fields (MB): Dirty + Writeback, the pages not yet on disk."""
    total = 0
    with open("/proc/meminfo") as f:
        for line in f:
            name, value = line.split(":", 1)
            if name in keys:
                total += int(value.split()[0])
    return total / 1024


def pressure_full_s(kind: str) -> float:
    """Seconds, since boot, in which every task of the machine was stalled on ``kind`` (io,
    memory) by the kernel's pressure stall information (0 where the kernel has none)."""
    try:
        with open(f"/proc/pressure/{kind}") as f:
            for line in f:
                if line.startswith("full"):
                    return int(line.rsplit("total=", 1)[1]) / 1e6
    except (OSError, IndexError, ValueError):
        pass
    return 0.0


def make_camera(root: Path, clock: MonotonicClock, pool: list[np.ndarray], rectify: bool,
                right_every: int) -> tuple[V4l2Camera, FakeZed]:
    """The driver over the V4L2 fake: a ZED 2 on USB 3 at /dev/video0 of a fake sysfs, with
    its calibration file (and both eyes rectified with it when ``rectify``)."""
    bus, dev, sys_root, dev_root = plug_zed(root / "sysfs", clock, content=pool)
    (root / "SN12345.conf").write_text(SAMPLE_CONF)
    cfg = parse_mapping(V4l2CameraConfig, {"device": "/dev/video0", "mode": "HD720",
                                           "fps": FPS, "both_eyes": True, "rectify": rectify,
                                           "right_every": right_every,
                                           "calibration": str(root / "SN12345.conf")})
    cam = V4l2Camera(cfg, DeviceContext(clock=clock), capture_factory=bus.capture,
                     sysfs_root=sys_root, dev_root=dev_root)
    return cam, dev


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="recording length (600)")
    ap.add_argument("--every", type=float, default=0.0,
                    help="print a line every S seconds (default: seconds / 10)")
    # the recorder's own flags, as `youbotloc record` has them (with its checks); the old
    # spellings of this benchmark still work, with a warning
    add_section_flags(ap, RecorderConfig, ("recorder",), only=RECORDER_KEYS, renamed=RENAMED,
                      deprecated={"workers": "encode_workers", "queue": "queue_frames",
                                  "writeback": "frame_writeback"}, check_at_parse=True)
    ap.add_argument("--right-every", type=int, default=1,
                    help="the right eye of every Nth frame only (camera.params.right_every)")
    ap.add_argument("--rectify", action="store_true",
                    help="rectify both eyes in the driver (camera.params.rectify)")
    ap.add_argument("--pool", type=int, default=8, help="distinct camera images (8)")
    ap.add_argument("--trace-memory", type=int, default=0, metavar="N",
                    help="trace Python allocations (tracemalloc, N frames per trace; slows the "
                    "run) and print the sites whose memory grew from the first minute to the end")
    ap.add_argument("--dir", help="the disk to write on: a temporary folder is made in this "
                    "folder and removed at the end (default: the system's temporary folder)")
    args = ap.parse_args()
    try:
        cfg = apply_flags(default_config(), args)
    except ConfigError as err:
        print(f"record_hd720: error: {err}", file=sys.stderr)
        return 2
    rc = dataclasses.replace(cfg.recorder, min_free_disk_mb=100.0, stop_free_disk_mb=50.0)
    cfg = dataclasses.replace(cfg, recorder=rc)
    root = Path(tempfile.mkdtemp(prefix="ybl-hd720-", dir=args.dir))
    pool = sbs_pool(args.pool)
    eyes = [np.ascontiguousarray(p[:, :EYE[0]]) for p in pool]
    print(f"HD720 stereo at {FPS} fps through the V4L2 driver: {EYE[0]}x{EYE[1]} per eye, "
          f"{rc.image_format}{f' q{rc.jpeg_quality}' if rc.image_format == 'jpeg' else ''}, "
          f"{rc.encode_workers} encoders, queue {rc.queue_size(FPS)} frames, "
          f"writeback {rc.frame_writeback}, {'rectified, ' if args.rectify else ''}"
          f"right eye every {args.right_every} frame(s), "
          f"{len(os.sched_getaffinity(0))} CPUs, load {os.getloadavg()[0]:.2f}")
    raw1 = raw_throughput(eyes, root / "raw1", 1, rc.jpeg_quality, rc.image_format)
    rawn = raw_throughput(eyes, root / "rawn", rc.encode_workers, rc.jpeg_quality,
                          rc.image_format)
    for d in ("raw1", "rawn"):
        shutil.rmtree(root / d)
    need = FPS * (1 + 1 / args.right_every)
    print(f"baseline, encode + write alone: {raw1:.0f} eye images/s on 1 thread, {rawn:.0f} on "
          f"{rc.encode_workers} ({rawn / 120:.2f} of the source's 120/s, {rawn / need:.2f} of "
          f"the {need:g}/s recorded)")

    clock = MonotonicClock()
    cam, dev = make_camera(root, clock, pool, args.rectify, args.right_every)
    dev.handed = deque(maxlen=1024)  # the fake's log of every frame: its newest only, counted
    samples: list[Sample] = []
    every = args.every or max(1.0, args.seconds / 10)
    t0 = [0.0, 0.0]  # wall, cpu at the first status
    qmax = [0]
    next_print = [every]
    psi0 = [pressure_full_s("io"), pressure_full_s("memory")]
    snaps: list[tracemalloc.Snapshot] = []
    if args.trace_memory:
        tracemalloc.start(args.trace_memory)

    def status(st: Any) -> None:
        now = time.monotonic()
        if not samples:
            t0[:] = [now, process_cpu_s()]
        cs = cam.stats
        s = Sample(now - t0[0], st.frames, st.rec_dropped, cs.dropped, cs.skipped, st.queue,
                   rss_mb(), process_cpu_s() - t0[1], meminfo_mb("Dirty", "Writeback"),
                   pressure_full_s("io"), pressure_full_s("memory"))
        samples.append(s)
        qmax[0] = max(qmax[0], st.queue)
        if args.trace_memory and len(snaps) < 2 and s.t_s >= (
                min(60.0, args.seconds / 4) if not snaps else args.seconds - 2.0):
            snaps.append(tracemalloc.take_snapshot().filter_traces(
                [tracemalloc.Filter(False, tracemalloc.__file__)]))
        if s.t_s + 0.5 >= next_print[0]:
            next_print[0] += every
            dt = s.t_s - (samples[-2].t_s if len(samples) > 1 else 0.0)
            print(f"  {s.t_s:6.0f} s  frames {s.frames:6d}  rec_dropped {s.rec_dropped}  "
                  f"cam dropped {s.cam_dropped} skipped {s.cam_skipped}  queue {s.queue:3d} "
                  f"(peak {qmax[0]})  RSS {s.rss_mb:5.0f} MB  CPU "
                  f"{(s.cpu_s - samples[-2].cpu_s) / dt if dt > 0 and len(samples) > 1 else 0:.2f}"
                  f" cores  dirty {s.dirty_mb:5.0f} MB  stalled io {s.io_full_s - psi0[0]:.1f} s"
                  f" memory {s.mem_full_s - psi0[1]:.1f} s  load {os.getloadavg()[0]:.2f}",
                  flush=True)

    out = root / "session"
    wall0, cpu0 = time.monotonic(), process_cpu_s()
    with ThreadCpu() as threads:
        record_session(cfg, DeviceContext(cfg, clock), out, args.seconds, status=status,
                       devices=Devices(BenchBase(clock), BenchArm(clock), cam),
                       clock_link=ClockLink(None, clock))
    wall, cpu = time.monotonic() - wall0, process_cpu_s() - cpu0
    sess = Session.open(out)
    c = sess.meta["counts"]
    size = sum(p.stat().st_size for d in ("frames", "right") if (out / d).is_dir()
               for p in (out / d).iterdir())
    gaps = [e for e in sess.events() if e["kind"] in ("base_gap", "arm_gap")]
    seq = sess.frames["seq"]
    # frames the driver delivered between the first and the last one recorded, not recorded
    # (recorder queue full, or replaced in the camera's slot before the recorder took them)
    missing = int(seq[-1] - seq[0] + 1 - len(seq)) if len(seq) else 0
    shutil.rmtree(root, ignore_errors=True)

    images = c["frames"] + c.get("right_frames", 0)
    t = sess.frames["t_ns"]
    span_s = (int(t[-1]) - int(t[0])) / 1e9 + 1 / FPS if len(t) else wall
    rate = images / span_s  # eye images recorded per second of camera time
    mid = samples[len(samples) // 2] if samples else None
    first = next((s for s in samples if s.t_s >= 5.0), samples[0] if samples else None)
    print(f"recorded {args.seconds:g} s: {c['frames']} left + {c.get('right_frames', 0)} right "
          f"frames written; the device handed out {dev.handed_total} and lost "
          f"{dev.device_dropped} in its V4L2 buffers (camera dropped {c['cam_dropped']}); "
          f"recorder dropped {c['rec_dropped']}; frames missing between the first and last "
          f"recorded {missing}; queue peak {qmax[0]} of {rc.queue_size(FPS)}")
    print(f"encode rate {rate:.1f} eye images/s = {rate / 120:.3f} of the source's 120/s; "
          f"{size / wall / 2**20:.1f} MB/s, {size / max(images, 1) / 1024:.0f} KiB per image")
    if first and mid and samples:
        end = samples[-1]
        print(f"RSS at {first.t_s:.0f} s {first.rss_mb:.0f} MB, at {mid.t_s:.0f} s "
              f"{mid.rss_mb:.0f} MB, at {end.t_s:.0f} s {end.rss_mb:.0f} MB "
              f"(min {min(s.rss_mb for s in samples):.0f}, max "
              f"{max(s.rss_mb for s in samples):.0f}); peak of the whole run "
              f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print(f"CPU {cpu / wall:.2f} cores of {len(os.sched_getaffinity(0))} over the recording "
          f"({cpu / max(images, 1) * 1e3:.2f} ms per eye image); load at the end "
          f"{os.getloadavg()[0]:.2f}")
    print(f"CPU per thread (cores): {threads.line()}")
    if samples:
        print(f"the machine: dirty + writeback pages at most {max(x.dirty_mb for x in samples):.0f}"
              f" MB; all tasks stalled on io {samples[-1].io_full_s - psi0[0]:.1f} s, on memory "
              f"{samples[-1].mem_full_s - psi0[1]:.1f} s (/proc/pressure)")
    if len(snaps) == 2:
        grown = [g for g in snaps[1].compare_to(snaps[0], "traceback") if g.size_diff > 0]
        total = sum(g.size_diff for g in snaps[1].compare_to(snaps[0], "filename"))
        print(f"Python allocations from the first snapshot to the last: {total / 2**20:+.1f} MB "
              f"in all; the sites that grew most:")
        for g in grown[:8]:
            where = " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in g.traceback)
            print(f"  {g.size_diff / 2**20:+7.2f} MB  {g.count_diff:+7d} blocks  {where}")
    longest = max((e["gap_s"] for e in gaps), default=0.0)
    print(f"stalls seen by the 100 Hz base and 10 Hz arm pollers (recorder.stream_gap_s "
          f"{rc.stream_gap_s:g} s): {len(gaps)}, the longest {longest:.2f} s")
    return 0 if c["rec_dropped"] == 0 and missing == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
