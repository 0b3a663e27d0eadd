"""Write a realistic (not clean) generated RGB-D sequence in the TUM layout, and time it.

    python bench/make_rgbd.py OUT [--frames 1000] [--width 640 --height 480] [--fps 30]
                              [--seed 0] [--clean]

A hand-held Kinect-type sensor in the simulator's kitchen-sized room (tests/fakes/rgbd_scene.py):
depth noise growing with distance squared, holes at depth edges and random dropouts, depth
taken by a camera 2.5 cm beside the colour camera, a few ms off the colour frame, plus a
residual shift, TUM fr1's lens distortion, motion blur, soft optics, exposure steps and sensor
noise; ``--clean`` turns all of that off. OUT must not
exist or be empty; it is written in a temporary sibling and renamed at the end, so a failure
leaves nothing behind. ``depth_to_color.txt`` (the 4x4 ``T_color_depth``) lies beside the lists.

Prints the generation rate with its ratio to the simulator's renderer alone (same size, same
poses, measured in the same run), and the ``youbotloc dataset import`` command line that takes
the sequence with its calibration.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fakes import rgbd_scene as rs
from youbotloc.dataset.format import staged_dataset
from youbotloc.errors import YoubotlocError

PATTERN = "train:140,select:20,skip:10,test:30"


def import_command(seq: rs.RgbdSequence, out: Path) -> str:
    """The ``dataset import`` command line for ``seq`` (written at ``out``)."""
    parts = ["youbotloc", "dataset", "import", "--tum-rgbd", str(out),
             "--out", f"{out}_dataset", "--intrinsics", seq.intrinsics_arg]
    if any(seq.distortion):
        parts += ["--distortion", seq.distortion_arg]
    if not np.allclose(seq.t_color_depth, np.eye(4)):
        parts += ["--depth-to-color", str(out / seq.extrinsic_path.name)]
    parts += ["--split-pattern", PATTERN]
    return " ".join(shlex.quote(p) for p in parts)


def render_rate(width: int, height: int, seed: int, n: int) -> float:
    """Frames per second of the simulator's renderer alone on the path's first ``n`` poses."""
    cam = rs.RgbdCamera(rs.kitchen_scene(seed), width, height, rs.SensorModel.clean(), seed=seed)
    poses = rs.HandHeldPath(seed=seed).poses(np.arange(n) / 30.0)
    t0 = time.perf_counter()
    for p in poses:
        cam.renderer.render(p)
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="the sequence folder to write (new or empty)")
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clean", action="store_true", help="no sensor degradation at all")
    a = ap.parse_args(argv)
    if a.frames < 1 or a.width < 8 or a.height < 8 or not 0 < a.fps <= 1000:
        print(f"make_rgbd: need --frames >= 1, an image of at least 8x8 and 0 < --fps <= 1000, "
              f"got {a.frames}, {a.width}x{a.height}, {a.fps}", file=sys.stderr)
        return 2
    if a.out.exists() and not (a.out.is_dir() and not any(a.out.iterdir())):
        print(f"make_rgbd: {a.out}: already exists (give a new or empty folder)", file=sys.stderr)
        return 2
    sensor = rs.SensorModel.clean() if a.clean else rs.SensorModel()
    rs.kitchen_scene(a.seed)  # built once, outside the timing
    try:
        with staged_dataset(a.out) as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            seq = rs.write_rgbd_sequence(tmp, a.frames, width=a.width, height=a.height, fps=a.fps,
                                      seed=a.seed, sensor=sensor)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    except (YoubotlocError, OSError) as err:
        print(f"make_rgbd: {err}", file=sys.stderr)
        return 2
    seq = dataclasses.replace(seq, root=a.out)
    base = render_rate(a.width, a.height, a.seed, min(a.frames, 60))
    rate = a.frames / wall
    print(f"wrote {a.frames} frames {a.width}x{a.height} ({'clean' if a.clean else 'realistic'})"
          f" to {a.out}")
    print(f"generation: {1000 * wall / a.frames:.1f} ms/frame wall, "
          f"{1000 * cpu / a.frames:.1f} ms/frame CPU (both threads), {rate:.1f} frames/s; "
          f"renderer alone {base:.1f} frames/s: generation/renderer = {rate / base:.2f}")
    print(f"depth scale {seq.depth_scale_m:g} m/unit; T_color_depth in "
          f"{seq.extrinsic_path}; residual depth shift {seq.residual_shift_px[0]:g} "
          f"{seq.residual_shift_px[1]:g} px (unmodelled)")
    print(import_command(seq, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
