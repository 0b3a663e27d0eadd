"""Benchmark: simulated camera rendering rate against a plain per-pixel numpy ray cast.

    python bench/render.py [--seconds 3] [--out DIR]

Measures, in the same run and on the same poses along the default shuttle route:
  * the homography renderer alone at the model's input size (336 x 188, one eye);
  * a whole simulated frame at 336 x 188 (camera pose from base + arm kinematics, render,
    exposure and sensor noise: what ``SimCamera`` does per frame);
  * a whole ZED VGA side-by-side frame (two 672 x 376 eyes = 1344 x 376, ``stereo: true``);
  * the per-pixel numpy ray cast of the same scene (``youbotloc.sim.render.raycast_reference``)
    at both sizes, as the baseline; each rate is printed with its ratio to the baseline.
Sample frames (fast and ray cast, same pose) are written to ``--out`` (default: a new
temporary directory) so they can be looked at.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from youbotloc import registry
from youbotloc.clock import VirtualClock, s_to_ns
from youbotloc.config import PluginSpec, default_config
from youbotloc.registry import DeviceContext
from youbotloc.sim.render import Renderer, raycast_reference
from youbotloc.sim.world import SIM_EPOCH_NS


class _Meter:
    """Frames per second of ``fn(t)`` cycling over ``times``, by wall time and by this
    process's CPU time (less disturbed by other processes on a shared machine)."""

    def __init__(self, fn, times: list) -> None:
        self.fn, self.times = fn, times
        self.n = 0
        self.wall = 0.0
        self.cpu = 0.0

    def run(self, seconds: float, min_n: int = 1) -> None:
        n = 0
        w0, c0 = time.perf_counter(), time.process_time()
        while True:
            self.fn(self.times[self.n % len(self.times)])
            self.n += 1
            n += 1
            if time.perf_counter() - w0 >= seconds and n >= min_n:
                break
        self.wall += time.perf_counter() - w0
        self.cpu += time.process_time() - c0

    @property
    def fps(self) -> float:
        return self.n / self.wall

    @property
    def cpu_fps(self) -> float:
        return self.n / self.cpu if self.cpu > 0 else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    ap.add_argument("--out", type=Path, help="where to write sample frames")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="youbotloc-render-"))
    out.mkdir(parents=True, exist_ok=True)

    cfg = default_config()
    ctx = DeviceContext(cfg, VirtualClock(SIM_EPOCH_NS))
    small = registry.create("camera", PluginSpec("sim", {"scale": 0.5}), ctx)
    vga = registry.create("camera", PluginSpec("sim", {"stereo": True}), ctx)
    world = small.world
    n_quads = len(world.scene.quads)
    # poses spread along the first lap of the route
    times = [SIM_EPOCH_NS + s_to_ns(float(t)) for t in np.linspace(0.0, 180.0, 61)]
    poses = [world.camera_pose(t) for t in times]
    idx = list(range(len(poses)))
    renderer = Renderer(world.scene, small.intrinsics)

    print(f"scene: {n_quads} textured quads (walls, floor, ceiling, furniture); "
          f"{len(poses)} poses along the route")
    k_small, k_vga = small.intrinsics, vga.intrinsics
    meters = {
        "ray_small": _Meter(lambda i: raycast_reference(world.scene, k_small, poses[i]), idx),
        "fast": _Meter(lambda i: renderer.render(poses[i]), idx),
        "small": _Meter(lambda t: small.render_at(t, 1), times),
        "ray_vga": _Meter(lambda i: (raycast_reference(world.scene, k_vga, poses[i]),
                                     raycast_reference(world.scene, k_vga, poses[i])), idx),
        "vga": _Meter(lambda t: vga.render_at(t, 1), times),
    }
    # interleaved rounds, so a burst of load from other processes hits every method alike
    rounds = 3
    for _ in range(rounds):
        for m in meters.values():
            m.run(args.seconds / rounds)
    rows = [
        ("numpy ray cast, 336x188 (baseline)", "ray_small", "ray_small"),
        ("homography renderer only, 336x188", "fast", "ray_small"),
        ("sim frame 336x188 (pose+render+noise)", "small", "ray_small"),
        ("numpy ray cast, VGA side by side 1344x376", "ray_vga", "ray_vga"),
        ("sim frame VGA side by side 1344x376", "vga", "ray_vga"),
    ]
    print(f"{'what':42s} {'fps':>8s} {'cpu fps':>8s} {'frames':>7s} {'x baseline':>11s}")
    for name, key, base in rows:
        m, b = meters[key], meters[base]
        print(f"{name:42s} {m.fps:8.1f} {m.cpu_fps:8.1f} {m.n:7d} {m.fps / b.fps:10.1f}x")
    r_small = meters["small"].fps
    print(f"(fps: frames per wall-clock second; cpu fps: per second of this process's CPU "
          f"time; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    cpu_small = meters["small"].cpu_fps
    verdict = "met" if r_small >= 150 else (
        "met per CPU-second (wall rate limited by other load)" if cpu_small >= 150 else "NOT met")
    print(f"target: >= 150 fps at 336x188 -> {verdict}")

    for k, i in enumerate((0, 20, 40)):
        img, _, _ = small.render_at(times[i], 1)
        cv2.imwrite(str(out / f"sim_336x188_{k}.png"), img)
        cv2.imwrite(str(out / f"raycast_336x188_{k}.png"),
                    raycast_reference(world.scene, k_small, poses[i]))
    left, right, _ = vga.render_at(times[10], 1)
    assert right is not None
    cv2.imwrite(str(out / "sim_vga_side_by_side.png"), np.hstack([left, right]))
    print(f"sample frames: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
