"""Camera benchmark: capture-thread overhead and the cost of split + colour conversion.

    python bench/camera.py [--seconds 2] [--modes VGA HD720]

1. A synthetic V4L2 source (a stand-in for ``cv2.VideoCapture`` that hands out a ready raw
   YUYV side-by-side buffer with a monotonic buffer time) is read (a) directly in a loop doing
   the driver's work (read, stamp, split, convert the left eye) and (b) through
   :class:`youbotloc.drivers.camera.v4l2.V4l2Camera`, whose thread does that work while a consumer
   takes the newest frame with ``latest()``. The ratio (b)/(a) is the thread's overhead; with a
   source paced at the ZED's top rate (VGA 100 fps, HD720 60 fps) the consumer should see every
   frame, with the age of each frame at hand-out.
2. Per frame at VGA and HD720: convert the whole side-by-side frame YUYV->BGR and slice the eye
   (what ``CONVERT_RGB=1`` costs) against splitting the raw buffer first and converting only one
   eye (what the driver does), and both eyes.

:class:`PoolCamera` (a ``ThreadedCamera`` handing out ready images) is the camera of the other
benches (``bench/recorder.py``, ``bench/runtime.py``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from youbotloc.clock import Clock, MonotonicClock
from youbotloc.config import parse_mapping
from youbotloc.drivers.camera import zed
from youbotloc.drivers.camera.base import Captured, ThreadedCamera
from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
from youbotloc.registry import DeviceContext


class PoolCamera(ThreadedCamera):
    """Ready images from ``pool``, in turn, on a real clock: at ``fps`` from open (frames the
    capture thread was too late for are dropped, as at a device), or with ``fps=0`` a new one as
    soon as the last was taken (lockstep: the consumer never waits for the camera)."""

    def __init__(self, pool: list[np.ndarray], fps: float, clock: Clock | None = None) -> None:
        super().__init__(None, clock=clock or MonotonicClock())
        self.pool, self.fps = pool, fps
        self.period_ns = int(1e9 / fps) if fps > 0 else 0
        self._lockstep = fps <= 0
        self._t0 = self._k = 0

    def describe(self) -> dict[str, object]:
        h, w = self.pool[0].shape[:2]
        return {"plugin": "PoolCamera", "mode": "VGA", "width": w, "height": h,
                "fps": self.fps}

    def _connect(self) -> None:
        self._t0, self._k = self.clock.now_ns(), 0

    def _disconnect(self) -> None:
        pass

    def _capture(self) -> Captured | None:
        missed = 0
        if self.period_ns:
            late = self.clock.now_ns() - (self._t0 + self._k * self.period_ns)
            if late > self.period_ns:
                missed = late // self.period_ns
                self._k += missed
            t = self._t0 + self._k * self.period_ns
            if self._pace_until(t):
                return None
        else:
            t = self.clock.now_ns()
        img = self.pool[self._k % len(self.pool)]
        self._k += 1
        return Captured(img, t, "sim", dropped_before=missed)


class SyntheticCapture:
    """Enough of ``cv2.VideoCapture`` (V4L2, ``CONVERT_RGB=0``) for the driver; ``fps=0`` hands
    out frames as fast as asked, else paces them like a camera."""

    def __init__(self, mode: zed.ZedMode, fps: float) -> None:
        rng = np.random.default_rng(0)
        bgr = cv2.GaussianBlur(rng.integers(0, 256, (mode.height, mode.width, 3),
                                            dtype=np.uint8), (7, 7), 2)
        self.raw = zed.bgr_to_yuyv(bgr).reshape(1, -1)
        self.mode = mode
        self.fps = fps
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: float(mode.width),
                      cv2.CAP_PROP_FRAME_HEIGHT: float(mode.height),
                      cv2.CAP_PROP_FPS: float(fps or mode.fps[-1]),
                      cv2.CAP_PROP_FOURCC: float(zed.fourcc_code("YUYV")),
                      cv2.CAP_PROP_BUFFERSIZE: 2.0}
        self.pos_msec = 0.0
        self.next_t = time.monotonic_ns()
        self.count = 0

    def isOpened(self) -> bool:  # OpenCV name
        return True

    def set(self, prop: int, value: float) -> bool:
        return True

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.pos_msec
        return self.props.get(prop, 0.0)

    def read(self) -> tuple[bool, np.ndarray]:
        if self.fps:
            self.next_t += int(1e9 / self.fps)
            delay = self.next_t - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
        self.pos_msec = time.monotonic_ns() / 1e6
        self.count += 1
        return True, self.raw

    def release(self) -> None:
        pass

    def getBackendName(self) -> str:  # OpenCV name
        return "synthetic"


def direct_rate(mode: zed.ZedMode, seconds: float) -> float:
    """Frames/s of read + stamp + split + convert in one loop, no thread."""
    cap = SyntheticCapture(mode, 0)
    clock = MonotonicClock()
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ok, buf = cap.read()
        clock.now_ns()
        cap.get(cv2.CAP_PROP_POS_MSEC)
        zed.decode_eyes(buf, width=mode.width, height=mode.height, pixel_format="YUYV",
                        sbs=True, eye="left")
        n += 1
    return n / seconds


def threaded(mode: zed.ZedMode, seconds: float, fps: float) -> dict[str, float]:
    """Frames/s captured by the driver's thread and delivered to a consumer, and frame ages."""
    source = SyntheticCapture(mode, fps)
    cfg = parse_mapping(V4l2CameraConfig, {"device": "0", "mode": mode.name,
                                           "fps": fps or mode.fps[-1],
                                           "reconnect": False})
    cam = V4l2Camera(cfg, DeviceContext(clock=MonotonicClock()),
                     capture_factory=lambda *a: source)
    delivered, ages, seq = 0, [], -1
    with cam:
        first = cam.latest(2.0)
        assert first is not None
        seq = first.seq
        start_new = cam.stats.new
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            f = cam.latest(1.0, newer_than=seq)
            if f is None:
                continue
            seq = f.seq
            delivered += 1
            ages.append(f.meta["age_ns"])
        elapsed = time.monotonic() - t0
        captured = cam.stats.new - start_new
    return {"captured": captured / elapsed, "delivered": delivered / elapsed,
            "source": source.count / elapsed,
            "age_ms_median": statistics.median(ages) / 1e6 if ages else float("nan"),
            "age_ms_p99": float(np.percentile(ages, 99)) / 1e6 if ages else float("nan")}


def per_frame_ms(fn, repeat: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat * 1e3


def conversion(mode: zed.ZedMode, repeat: int) -> dict[str, float]:
    raw = SyntheticCapture(mode, 0).raw
    yuyv = raw.reshape(mode.height, mode.width, 2)

    def whole_then_slice() -> None:
        bgr = cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUYV)
        np.ascontiguousarray(bgr[:, : mode.eye_width])

    def split_then_one() -> None:
        zed.decode_eyes(raw, width=mode.width, height=mode.height, pixel_format="YUYV",
                        sbs=True, eye="left")

    def split_then_both() -> None:
        zed.decode_eyes(raw, width=mode.width, height=mode.height, pixel_format="YUYV",
                        sbs=True, eye="left", both=True)

    return {"whole": per_frame_ms(whole_then_slice, repeat),
            "one": per_frame_ms(split_then_one, repeat),
            "both": per_frame_ms(split_then_both, repeat)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="length of each rate run")
    ap.add_argument("--modes", nargs="+", default=["VGA", "HD720"])
    ap.add_argument("--repeat", type=int, default=100, help="conversions per timing")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)  # comparable on a shared box; the Jetson has 4-8 cores to spare
    print(f"opencv {cv2.__version__}, 1 OpenCV thread, {args.seconds:g} s per run\n")
    print("1. capture thread overhead (synthetic YUYV source, left eye converted)")
    print(f"{'mode':7} {'direct fps':>10} {'thread fps':>10} {'ratio':>6} "
          f"{'consumer fps':>12} {'ratio':>6}")
    for name in args.modes:
        mode = zed.mode_by_name(name)
        raw = direct_rate(mode, args.seconds)
        t = threaded(mode, args.seconds, 0)
        print(f"{mode.name:7} {raw:10.1f} {t['captured']:10.1f} {t['captured'] / raw:6.2f} "
              f"{t['delivered']:12.1f} {t['delivered'] / raw:6.2f}")
    print("\n   paced at the mode's top rate: every frame should reach the consumer")
    print(f"{'mode':7} {'source fps':>10} {'consumer fps':>12} {'ratio':>6} "
          f"{'age median ms':>13} {'age p99 ms':>10}")
    for name in args.modes:
        mode = zed.mode_by_name(name)
        t = threaded(mode, args.seconds, mode.fps[-1])
        print(f"{mode.name:7} {t['source']:10.1f} {t['delivered']:12.1f} "
              f"{t['delivered'] / t['source']:6.2f} {t['age_ms_median']:13.2f} "
              f"{t['age_ms_p99']:10.2f}")
    print("\n2. split + YUYV->BGR per frame (ms)")
    print(f"{'mode':7} {'whole+slice':>11} {'split+1 eye':>11} {'ratio':>6} "
          f"{'split+2 eyes':>12} {'ratio':>6}")
    for name in args.modes:
        mode = zed.mode_by_name(name)
        c = conversion(mode, args.repeat)
        print(f"{mode.name:7} {c['whole']:11.3f} {c['one']:11.3f} {c['one'] / c['whole']:6.2f} "
              f"{c['both']:12.3f} {c['both'] / c['whole']:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
