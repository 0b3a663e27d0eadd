"""Benchmark: can the recorder keep up with the ZED at VGA 30 and 60 fps, in bounded memory?

A synthetic camera (``bench.camera.PoolCamera``, a ``ThreadedCamera``) delivers 672x376 frames
(one ZED VGA eye) on the host clock in real time,
with a 100 Hz base and a 10 Hz arm, into a real session folder. Reported per rate: frames
written, frames the recorder dropped (its queue was full), the encode queue's peak, and the
process's resident memory (sampled every second; peak from getrusage). The baseline, measured in
the same run: raw encode-and-write throughput of the same frames, one thread and
``recorder.encode_workers`` threads, with no recorder around it.

    python bench/recorder.py [--seconds 10] [--rates 30,60] [--workers 2] [--long 0]

``--long S`` adds an S-second recording at 30 fps (e.g. 3600 for the one-hour RSS check).
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.camera import PoolCamera
from youbotloc.clock import MonotonicClock
from youbotloc.config import default_config
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.record.clocksync import ClockLink
from youbotloc.record.encode import encode_image
from youbotloc.record.recorder import Devices, record_session
from youbotloc.registry import DeviceContext
from youbotloc.types import BaseSample, JointState, Odometry, WheelState

W, H = 672, 376


def frame_pool(n: int = 16, seed: int = 0, size: tuple[int, int] = (W, H)) -> list[np.ndarray]:
    """Camera-like images of ``size`` (w, h): smooth shading, edges and sensor noise (JPEG
    cost like a lab); the shapes scale with the width, so every size shows the same scene."""
    import cv2
    w, h = size
    s = w / W
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        base = rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8)
        img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
        for _ in range(12):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.rectangle(img, (x, y), (x + round(60 * s), y + round(40 * s)),
                          tuple(int(c) for c in rng.integers(0, 255, 3)), -1)
        img = cv2.add(img, np.asarray(rng.integers(0, 6, img.shape, dtype=np.uint8)))
        out.append(np.roll(img, round(7 * s) * k, axis=1))
    return out


class BenchBase(BaseDriver):
    def __init__(self, clock: MonotonicClock) -> None:
        self.clock = clock
        self.n = 0

    def read(self) -> BaseSample:
        self.n += 1
        t = self.clock.now_ns()
        return BaseSample(WheelState(t, self.clock.name, (self.n,) * 4, (0.1,) * 4, (0.0,) * 4),
                          Odometry(t, self.clock.name, 0.001 * self.n, 0.0, 0.0))


class BenchArm(ArmDriver):
    def __init__(self, clock: MonotonicClock) -> None:
        self.clock = clock

    def read(self) -> JointState:
        return JointState(self.clock.now_ns(), self.clock.name,
                          (2.9496, 0.65, -1.85, 3.25, 2.9234))

    def command_positions(self, q: Any) -> None:
        pass


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def raw_throughput(pool: list[np.ndarray], out: Path, threads: int, quality: int,
                   image_format: str = "jpeg", seconds: float = 3.0) -> float:
    """Frames per second of encode + atomic write alone, on ``threads`` threads."""
    out.mkdir(parents=True, exist_ok=True)
    count = [0] * threads
    stop = time.monotonic() + seconds

    def work(k: int) -> None:
        i = 0
        while time.monotonic() < stop:
            data = encode_image(pool[i % len(pool)], image_format, quality)
            p = out / f"{k}_{i % 200:06d}.{'png' if image_format == 'png' else 'jpg'}"
            tmp = p.with_name(p.name + ".tmp")
            tmp.write_bytes(data)
            tmp.replace(p)
            i += 1
        count[k] = i
    ths = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
    t0 = time.monotonic()
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    return sum(count) / (time.monotonic() - t0)


def record(fps: float, seconds: float, workers: int, root: Path,
           pool: list[np.ndarray]) -> dict[str, Any]:
    cfg = default_config()
    cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(
        cfg.recorder, encode_workers=workers, min_free_disk_mb=100.0, stop_free_disk_mb=50.0))
    clock = MonotonicClock()
    ctx = DeviceContext(cfg, clock)
    samples: list[float] = []
    qmax = [0]

    def status(st: Any) -> None:
        samples.append(rss_mb())
        qmax[0] = max(qmax[0], st.queue)
    out = root / f"s{fps:g}"
    t0 = time.monotonic()
    record_session(cfg, ctx, out, seconds, status=status,
                   devices=Devices(BenchBase(clock), BenchArm(clock),
                                   PoolCamera(pool, fps, clock)),
                   clock_link=ClockLink(None, clock))
    wall = time.monotonic() - t0
    import json
    meta = json.loads((out / "session.json").read_text())
    c = meta["counts"]
    size = sum(p.stat().st_size for p in (out / "frames").iterdir())
    shutil.rmtree(out)
    return {"fps": fps, "frames": c["frames"], "expected": int(seconds * fps),
            "rec_dropped": c["rec_dropped"], "cam_dropped": c["cam_dropped"],
            "written_fps": c["frames"] / wall, "queue_max": qmax[0],
            "rss_first": samples[0] if samples else rss_mb(),
            "rss_last": samples[-1] if samples else rss_mb(),
            "rss_max": max(samples) if samples else rss_mb(), "mb_s": size / wall / 2**20}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", default="30,60")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--long", type=float, default=0.0, metavar="S")
    ap.add_argument("--dir", help="the disk to write on: a temporary folder is made in this "
                    "folder and removed at the end (default: the system's temporary folder)")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="ybl-bench-", dir=args.dir))
    pool = frame_pool()
    q = default_config().recorder.jpeg_quality
    raw1 = raw_throughput(pool, root / "raw1", 1, q)
    rawn = raw_throughput(pool, root / "rawn", args.workers, q)
    shutil.rmtree(root / "raw1")
    shutil.rmtree(root / "rawn")
    print(f"frames {W}x{H} JPEG q{q}; raw encode+write: {raw1:.0f} fps on 1 thread, "
          f"{rawn:.0f} fps on {args.workers} threads")
    runs = [(float(r), args.seconds) for r in args.rates.split(",")]
    if args.long:
        runs.append((30.0, args.long))
    for fps, secs in runs:
        r = record(fps, secs, args.workers, root, pool)
        print(f"{fps:4.0f} fps x {secs:g} s: {r['frames']}/{r['expected']} frames written, "
              f"recorder dropped {r['rec_dropped']}, camera dropped {r['cam_dropped']}, "
              f"queue peak {r['queue_max']}, {r['mb_s']:.1f} MB/s; load {fps / rawn:.2f} of "
              f"raw capacity ({fps / raw1:.2f} of one thread); RSS {r['rss_first']:.0f} -> "
              f"{r['rss_last']:.0f} MB (max {r['rss_max']:.0f})")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS of the whole run: {peak:.0f} MB")
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
