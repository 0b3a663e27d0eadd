"""Live runtime throughput, latency and memory against the bare model forward pass.

    python bench/runtime.py                # thesis network at 336x188, torch and onnxruntime
    python bench/runtime.py --seconds 10 --backends onnxruntime
    python bench/runtime.py --localizer    # also: the map localizer's thread beside the CNN

For each backend, in a fresh child process (so peak memory is that backend's alone):

* **bare**: the model's forward pass alone on preprocessed frames, batch 1, back to back,
  measured in short slices interleaved with the live runs (the ratio is the median over
  slices, so a machine shared with other work does not skew it);
* **live, fast camera** (250 fps, faster than the model): the whole runtime (newest frame ->
  preprocessing -> model -> pose), with preprocessing overlapped on the grab thread and
  sequential on the main thread: pipeline fps over bare fps is the overhead ratio (aim >= 0.95);
* **live, 100 fps camera**: a camera thread delivering ZED VGA frames (672x376 per eye) at
  100 fps: does the runtime keep up (fps, stale frames dropped, capture-to-pose latency)?
* peak resident memory of the child process (``ru_maxrss``).
* with ``--localizer``: the 30 fps live run again with the geometric localizer on its own
  thread (a stereo map of the same frames, built once): CNN poses per second beside the same
  run without it, localizations per second and their wall-clock compute time. On 2 cores the
  two share the CPU, so the ratio says what the localizer costs the CNN.

The model has random weights (speed does not depend on them); frames are rendered once by the
simulated ZED.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the "fast camera": faster than any backend here, so the model limits the live fps
FAST_FPS = 250.0
sys.path.insert(0, str(ROOT))


# -- helpers used in the child ---------------------------------------------------------------

def peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM: unlike ru_maxrss it is not inherited from
    the parent across fork + exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(backend: str, model_path: str, frames_path: str, seconds: float, iters: int,
          rounds: int, map_path: str = "") -> None:
    from bench.camera import PoolCamera  # a ThreadedCamera; fps=0: lockstep, never waited for
    from youbotloc.clock import MonotonicClock
    from youbotloc.config import loads_config
    from youbotloc.infer.backends import open_model
    from youbotloc.infer.notify import Notifier
    from youbotloc.infer.runtime import Runtime

    frames = list(np.load(frames_path)["frames"])
    model = open_model(model_path, backend=backend, device="cpu")
    xs = [model.preprocess(f) for f in frames]
    for x in xs[:5]:
        model.backend.infer(x)  # warm-up
    t0 = time.perf_counter()
    for i in range(iters):
        model.preprocess(frames[i % len(frames)], xs[0])
    pre_s = (time.perf_counter() - t0) / iters

    def bare(duration: float) -> float:
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < duration:
            model.backend.infer(xs[n % len(xs)])
            n += 1
        return n / (time.perf_counter() - t0)

    def live(fps: float, overlap: bool, duration: float) -> dict[str, Any]:
        cfg = loads_config("runtime: {pose_guard: {mode: 'off'}, fusion: {enabled: false}, "
                           f"overlap: {str(overlap).lower()}}}\n")
        cam = PoolCamera(frames, fps)
        rt = Runtime(cfg, MonotonicClock(), model, cam, [], notifier=Notifier({}))
        s = rt.run(seconds=duration)
        return {"fps": s.fps, "latency_mean_ms": s.latency_mean_ms,
                "latency_p95_ms": s.latency_p95_ms, "poses": s.poses,
                "camera_frames": cam.stats.new}

    # the machine may be shared: interleave short bare and live slices and pair them
    bare_fps, r_overlap, r_seq = [], [], []
    slice_s = max(1.0, seconds / rounds)
    for _ in range(rounds):
        b = bare(slice_s)
        lo = live(FAST_FPS, True, slice_s)["fps"]
        ls = live(FAST_FPS, False, slice_s)["fps"]
        b2 = bare(slice_s)
        bm = (b + b2) / 2
        bare_fps.append(bm)
        r_overlap.append(lo / bm)
        r_seq.append(ls / bm)
    med_bare = float(np.median(bare_fps))
    out: dict[str, Any] = {"backend": model.backend.describe(), "bare_fps": med_bare,
                           "bare_ms": 1e3 / med_bare, "preprocess_ms": pre_s * 1e3,
                           "ratio_overlap": float(np.median(r_overlap)),
                           "ratio_seq": float(np.median(r_seq)),
                           "ratios_overlap": r_overlap, "ratios_seq": r_seq}
    out["cam100"] = live(100.0, True, seconds)
    if map_path:
        from youbotloc.localize.localizer import MapLocalizer
        cfg = loads_config("runtime: {pose_guard: {mode: 'off'}, fusion: {enabled: false}}\n")
        plain = live(30.0, True, seconds)
        loc = MapLocalizer.open(map_path)
        try:
            cam = PoolCamera(frames, 30.0)
            rt = Runtime(cfg, MonotonicClock(), model, cam, [], localizer=loc,
                         notifier=Notifier({}))
            s = rt.run(seconds=seconds)
        finally:
            loc.close()
        out["localizer"] = {"cnn_fps_alone": plain["fps"], "cnn_fps": s.fps,
                            "geo_rate_hz": s.geometric_rate_hz, "geo_accepted": s.geometric,
                            "geo_attempts": s.geometric_attempts,
                            "geo_ms": s.geometric_compute_ms_mean,
                            "geo_p95_ms": s.geometric_compute_ms_p95,
                            "cnn_ms": s.cnn_compute_ms_mean}
    out["peak_rss_mb"] = peak_rss_mb()
    out["torch_imported"] = "torch" in sys.modules
    print(json.dumps(out))


# -- parent ----------------------------------------------------------------------------------

def prepare(tmp: Path, n_frames: int, with_map: bool = False) -> tuple[Path, Path, Path, str]:
    import torch

    from youbotloc.config import default_config
    from youbotloc.model.export import export_onnx
    from youbotloc.model.io import ModelMeta, save_model
    from youbotloc.model.nets import build
    from youbotloc.registry import DeviceContext
    from youbotloc.sim.camera import SimCamera
    torch.manual_seed(0)
    module = build("thesis", {"outputs": 3}, (336, 188), pretrained=False)
    meta = ModelMeta(architecture="thesis", input_width=336, input_height=188,
                     camera={"mode": "VGA", "eye": "left", "width": 672, "height": 376})
    pt = save_model(tmp / "thesis.pt", module, meta)
    onnx_path = tmp / "thesis.onnx"
    export_onnx(pt, onnx_path)
    map_path = ""
    if with_map:  # the map's own stereo frames, so that the localizer has work to verify
        from youbotloc.dataset.format import Dataset
        from youbotloc.images import read_image
        from youbotloc.localize.map import build_map
        from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset
        make_sim_dataset(tmp / "ds", SimDataSpec(frames=n_frames, period_s=0.25))
        ds = Dataset.open(tmp / "ds")
        map_path = str(build_map(ds, np.arange(len(ds)), tmp / "map.npz").path)
        frames = [read_image(ds.root / name) for name in ds.labels["image"]]
    else:
        cfg = default_config()
        cam = SimCamera(None, DeviceContext.for_config(cfg))
        t0 = cam.clock.now_ns()
        frames = [cam.render_at(t0 + i * 100_000_000, key=i)[0].copy()
                  for i in range(n_frames)]
    fp = tmp / "frames.npz"
    np.savez(fp, frames=np.stack(frames))
    return pt, onnx_path, fp, map_path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0,
                    help="time per measurement kind and backend (default 5)")
    ap.add_argument("--iters", type=int, default=100, help="preprocessing runs timed (100)")
    ap.add_argument("--rounds", type=int, default=5,
                    help="interleaved bare/live slices; the median ratio is reported (5)")
    ap.add_argument("--backends", default="torch,onnxruntime")
    ap.add_argument("--localizer", action="store_true",
                    help="also run the map localizer's thread beside the CNN (builds a map)")
    ap.add_argument("--child", nargs=4, metavar=("BACKEND", "MODEL", "FRAMES", "SECONDS"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--child-map", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        b, m, f, s = args.child
        child(b, m, f, float(s), args.iters, args.rounds, args.child_map)
        return 0
    with tempfile.TemporaryDirectory() as d:
        pt, onnx_path, fp, map_path = prepare(Path(d), 24, args.localizer)
        results = []
        for b in args.backends.split(","):
            model = onnx_path if b == "onnxruntime" else pt
            r = subprocess.run([sys.executable, __file__, "--iters", str(args.iters),
                                "--rounds", str(args.rounds), "--child-map", map_path,
                                "--child",
                                b, str(model), str(fp), str(args.seconds)],
                               capture_output=True, text=True, check=False)
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                return 1
            results.append(json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"thesis network, input 336x188 from 672x376 frames, batch 1, "
          f"{sys.platform}, {len(__import__('os').sched_getaffinity(0))} CPUs")
    hdr = (f"{'backend':<20} {'bare ms':>8} {'bare fps':>9} {'pre ms':>7} | {'live fps':>8} "
           f"{'ratio':>6} {'seq fps':>8} {'ratio':>6} | {'@100fps':>7} {'lat ms':>7} "
           f"{'p95':>6} {'drop%':>6} | {'RSS MB':>7}")
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        cam = r["cam100"]
        drop = 100.0 * (1.0 - cam["poses"] / max(1, cam["camera_frames"]))
        print(f"{r['backend']:<20} {r['bare_ms']:>8.2f} {r['bare_fps']:>9.1f} "
              f"{r['preprocess_ms']:>7.2f} | {r['bare_fps'] * r['ratio_overlap']:>8.1f} "
              f"{r['ratio_overlap']:>6.3f} {r['bare_fps'] * r['ratio_seq']:>8.1f} "
              f"{r['ratio_seq']:>6.3f} | {cam['fps']:>7.1f} "
              f"{cam['latency_mean_ms']:>7.2f} {cam['latency_p95_ms']:>6.2f} {drop:>6.1f} | "
              f"{r['peak_rss_mb']:>7.0f}")
        print(f"{'':<20} ratios per slice: overlap "
              f"{' '.join(f'{x:.2f}' for x in r['ratios_overlap'])}; sequential "
              f"{' '.join(f'{x:.2f}' for x in r['ratios_seq'])}")
    for r in results:
        lo = r.get("localizer")
        if lo:
            print(f"{r['backend']:<20} 30 fps camera: CNN {lo['cnn_fps_alone']:.1f} poses/s "
                  f"alone, {lo['cnn_fps']:.1f} with the localizer thread (ratio "
                  f"{lo['cnn_fps'] / max(lo['cnn_fps_alone'], 1e-9):.2f}); localizer "
                  f"{lo['geo_rate_hz']:.1f}/s, {lo['geo_accepted']} of {lo['geo_attempts']} "
                  f"accepted, {lo['geo_ms']:.1f} ms mean / {lo['geo_p95_ms']:.1f} ms p95 "
                  f"wall-clock compute (CNN {lo['cnn_ms']:.1f} ms)")
    print(f"ratio = live fps / bare forward fps with a {FAST_FPS:g} fps camera (aim >= 0.95), "
          "preprocessing overlapped (live) or sequential (seq); @100fps = a 100 fps camera "
          "(ZED VGA): pose fps, capture-to-pose latency, % of camera frames not processed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
