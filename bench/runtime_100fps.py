"""Benchmark: the live runtime fed by a ZED at VGA 100 fps through the V4L2 driver, onnxruntime.

    python bench/runtime_100fps.py [--seconds 10] [--rounds 3] [--threads 0] [--ort-profile]
    python bench/runtime_100fps.py --int8     # the same for the int8 model, fp32 beside it

The camera is the V4L2 fake of the tests (``tests/fakes/cv2_capture.py``: a ZED on a fake
``cv2.VideoCapture``, raw YUYV 1344x376 side-by-side buffers at 100 fps with
``CLOCK_MONOTONIC`` buffer times) serving frames the simulated ZED rendered; the real driver
(``youbotloc.drivers.camera.v4l2``: split, YUYV->BGR of the left eye) feeds the real
:class:`youbotloc.infer.runtime.Runtime` (newest frame -> preprocessing -> onnxruntime ->
pose), the thesis network at 336x188 on the CPU, in a child process that never imports torch.

Printed, all measured in the same run (the machine may be shared: the bare forward pass is
timed in slices interleaved with the live runs, and each live figure is paired with the bare
ones around it):

* the baseline: the model's forward pass alone, back to back on prepared inputs (the most
  poses per second the network allows on this CPU), as a ratio to the camera's 100 fps;
* the cost of each stage per frame: the driver's split + YUYV->BGR, preprocessing, the forward
  pass, and, with ``--ort-profile``, onnxruntime's time per node;
* the live runs, with preprocessing overlapped on the grab thread (``runtime.overlap: true``,
  the default) and sequential: poses per second against the source rate (100) and against the
  bare rate, capture-to-pose latency, frames not processed (stale), frames the device lost,
  and the CPU each thread used.

With ``--int8`` the same runs are made twice, in two child processes: the fp32 export (the
baseline) and its int8 quantization (``youbotloc.model.quantize``, the ``export:`` defaults,
calibrated on the benchmark's generated frames: the speed does not depend on what calibrated
it, its accuracy does, so this int8 file is for timing only), and the int8 live rate is printed
against the source's 100/s and against the fp32 live rate measured in the same run.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FPS = 100


def ort_profile(onnx_path: str, x: np.ndarray, threads: int, runs: int = 100
                ) -> list[tuple[str, float]]:
    """Mean ms per node kind (op and output name) over ``runs`` forward passes."""
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        so.intra_op_num_threads = threads
    so.enable_profiling = True
    so.profile_file_prefix = str(Path(tempfile.gettempdir()) / f"ybl-ort-{os.getpid()}")
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    for _ in range(runs):
        sess.run(None, {name: x})
    path = sess.end_profiling()
    events = json.loads(Path(path).read_text())
    Path(path).unlink()
    total: dict[str, float] = defaultdict(float)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            node = e["name"][: -len("_kernel_time")].removesuffix("_nchwc")
            total[f"{e['args'].get('op_name', '?')} {node}"] += e["dur"] / 1e3 / runs
    return sorted(total.items(), key=lambda kv: -kv[1])


def child(onnx_path: str, frames_path: str, seconds: float, rounds: int, threads: int,
          profile: bool) -> None:
    import cv2

    from bench._timing import NATIVE, ThreadCpu, median_ms, rate
    from tests.fakes.cv2_capture import plug_zed
    from youbotloc.clock import MonotonicClock
    from youbotloc.config import loads_config, parse_mapping
    from youbotloc.drivers.camera import zed
    from youbotloc.drivers.camera.v4l2 import V4l2Camera, V4l2CameraConfig
    from youbotloc.infer.backends import open_model
    from youbotloc.infer.notify import Notifier
    from youbotloc.infer.runtime import Runtime
    from youbotloc.registry import DeviceContext

    eyes = list(np.load(frames_path)["frames"])
    sbs = [np.ascontiguousarray(np.hstack([e, np.roll(e, -6, axis=1)])) for e in eyes]
    model = open_model(onnx_path, backend="onnxruntime", device="cpu", threads=threads)
    xs = [model.preprocess(e) for e in eyes]
    buf = model.preprocessor.new_buffer()
    raw = zed.bgr_to_yuyv(sbs[0]).reshape(1, -1)
    h, w = sbs[0].shape[:2]
    stages = {
        "decode": median_ms(lambda: zed.decode_eyes(raw, width=w, height=h, pixel_format="YUYV",
                                              sbs=True, eye="left"), 200),
        "preprocess": median_ms(lambda: model.preprocess(eyes[0], buf), 200),
        "forward": median_ms(lambda: model.backend.infer(xs[0]), 50),
    }

    inputs = itertools.cycle(xs)

    def bare(duration: float) -> float:
        return rate(lambda: model.backend.infer(next(inputs)), duration)

    def live(overlap: bool, duration: float) -> dict[str, Any]:
        clock = MonotonicClock()
        with tempfile.TemporaryDirectory() as d:
            bus, dev, sys_root, dev_root = plug_zed(Path(d), clock, content=sbs)
            cam = V4l2Camera(parse_mapping(V4l2CameraConfig, {
                "device": "/dev/video0", "mode": "VGA", "fps": FPS}),
                DeviceContext(clock=clock), capture_factory=bus.capture, sysfs_root=sys_root,
                dev_root=dev_root)
            cfg = loads_config("runtime: {pose_guard: {mode: 'off'}, fusion: {enabled: false}, "
                               f"overlap: {str(overlap).lower()}}}\n")
            rt = Runtime(cfg, clock, model, cam, [], notifier=Notifier({}))
            with ThreadCpu() as cpu:
                s = rt.run(seconds=duration)
        return {"fps": s.fps, "lat_ms": s.latency_mean_ms, "p95_ms": s.latency_p95_ms,
                "seen": s.frames_seen, "stale": s.dropped_stale, "handed": dev.handed_total,
                "lost": dev.device_dropped, "skipped": cam.stats.skipped,
                "cnn_ms": s.cnn_compute_ms_mean, "cpu": cpu.cores()}

    runs: dict[str, list[dict[str, Any]]] = {"overlap": [], "sequential": []}
    slice_s = max(2.0, seconds / rounds)
    for _ in range(rounds):
        for mode in runs:
            b1 = bare(1.0)
            r = live(mode == "overlap", slice_s)
            r["bare"] = (b1 + bare(1.0)) / 2
            runs[mode].append(r)
    out: dict[str, Any] = {"backend": model.backend.describe(), "stages": stages, "runs": runs,
                           "cv2_threads": cv2.getNumThreads(), "native": NATIVE,
                           "ort_threads": threads or "default"}
    if profile:
        out["profile"] = ort_profile(str(model.run_path), xs[0], threads)
    print(json.dumps(out))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0,
                    help="live time per mode, split into --rounds slices (10)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0,
                    help="onnxruntime intra-op threads (runtime.threads; 0: its default)")
    ap.add_argument("--ort-profile", action="store_true", help="onnxruntime's time per node")
    ap.add_argument("--int8", action="store_true",
                    help="also the int8 model (calibrated on the generated frames), fp32 "
                         "as the baseline beside it")
    ap.add_argument("--child", nargs=2, metavar=("MODEL", "FRAMES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child[0], args.child[1], args.seconds, args.rounds, args.threads,
              args.ort_profile)
        return 0
    from bench.runtime import prepare
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as d:
        pt, onnx_path, frames, _ = prepare(Path(d), 24)
        models = {"fp32": onnx_path}
        if args.int8:
            models["int8"] = _int8(pt, frames, Path(d) / "thesis.int8.onnx")
        for name, path in models.items():
            cmd = [sys.executable, __file__, "--seconds", str(args.seconds), "--rounds",
                   str(args.rounds), "--threads", str(args.threads), "--child", str(path),
                   str(frames)] + (["--ort-profile"] if args.ort_profile else [])
            r = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                return 1
            results[name] = json.loads(r.stdout.strip().splitlines()[-1])
    live = {name: report(res, name if args.int8 else "") for name, res in results.items()}
    if args.int8:
        f, q = live["fp32"], live["int8"]
        print(f"int8 against fp32, live ({OVERLAP}, median slice): {q:.1f} against {f:.1f} "
              f"poses/s = {q / f:.2f}x; int8 reaches {q / FPS:.2f} of the source's {FPS}/s")
    print(f"'{results['fp32']['native']}': threads Python did not start (onnxruntime's "
          "intra-op pool, OpenCV's)")
    return 0


#: the live mode compared across models
OVERLAP = "overlap"


def _int8(pt: Path, frames: Path, out: Path) -> Path:
    """The int8 file of ``pt``, calibrated on the generated frames (timing only)."""
    from youbotloc.model.io import read_meta
    from youbotloc.model.preprocess import preprocess
    from youbotloc.model.quantize import quantize_for_timing
    meta = read_meta(pt)
    inputs = np.stack([preprocess(f, meta) for f in np.load(frames)["frames"]])
    return quantize_for_timing(pt, out, inputs)


def report(res: dict[str, Any], label: str) -> float:
    """Print one model's figures; the median live poses/s of the overlap mode."""
    st = res["stages"]
    tag = f"[{label}] " if label else ""
    print(f"{tag}ZED VGA 672x376 left eye at {FPS} fps through the V4L2 driver -> runtime -> "
          f"thesis network 336x188, {res['backend']}, {res['ort_threads']} intra-op threads, "
          f"{len(os.sched_getaffinity(0))} CPUs, load {os.getloadavg()[0]:.2f}")
    bares = [x["bare"] for m in res["runs"].values() for x in m]
    bare = float(np.median(bares))
    print(f"{tag}baseline, forward pass alone: {1e3 / bare:.2f} ms = {bare:.1f} poses/s = "
          f"{bare / FPS:.2f} of the source's {FPS}/s (slices {min(bares):.1f} to "
          f"{max(bares):.1f})")
    print(f"{tag}per frame (median ms, one call at a time): driver split + YUYV->BGR "
          f"{st['decode']:.2f}, preprocessing {st['preprocess']:.2f}, forward "
          f"{st['forward']:.2f}")
    out = 0.0
    for mode, rs in res["runs"].items():
        fps = [x["fps"] for x in rs]
        k = int(np.argsort(fps)[len(fps) // 2])
        m = rs[k]
        if mode == OVERLAP:
            out = m["fps"]
        cpu = ", ".join(f"{n} {v:.2f}" for n, v in m["cpu"].items() if v >= 0.005)
        print(f"{tag}live, {mode:<10}: {m['fps']:.1f} poses/s = {m['fps'] / FPS:.2f} of the "
              f"source, {m['fps'] / m['bare']:.2f} of the bare rate beside it (slices "
              f"{' '.join(f'{x:.1f}' for x in fps)}); latency {m['lat_ms']:.1f} ms mean, "
              f"{m['p95_ms']:.1f} p95; of {m['handed']} frames the device handed out "
              f"{m['seen']} were taken, {m['stale']} stale, {m['lost']} lost in its buffers; "
              f"forward {m['cnn_ms']:.2f} ms in the loop")
        q = max(rs, key=lambda x: x["bare"])  # the quietest slice
        print(f"{tag}  CPU per thread (cores): {cpu}; quietest slice: {q['fps']:.1f} poses/s "
              f"with the bare rate {q['bare']:.1f} beside it ({q['fps'] / q['bare']:.2f})")
    if res.get("profile"):
        prof = res["profile"]
        tot = sum(v for _, v in prof)
        print(f"{tag}onnxruntime per node (mean ms of {tot:.2f} per forward pass):")
        for name, v in prof[:8]:
            print(f"  {v:7.3f} ms {100 * v / tot:5.1f}%  {name}")
    return out


if __name__ == "__main__":
    sys.exit(main())
