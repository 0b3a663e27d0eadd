"""Benchmark: ``dataset build`` label alignment for one hour of data.

51,000 frames (the thesis's hour at ~14 fps) against 100 Hz odometry (360,000 samples): our
vectorised interpolation (linear position, shortest-arc yaw, gap check, camera transform) side
by side with ``pandas.merge_asof(direction="nearest")`` on the same arrays (pandas only here).
Also reports how far each result is from the true pose.

    python bench/dataset_align.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def make_data(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    hour = 3600 * 10**9
    t_odo = np.arange(0, hour, 10_000_000, dtype=np.int64)  # 100 Hz
    t_odo = t_odo + rng.integers(-200_000, 200_000, t_odo.size)  # read jitter
    t_odo.sort()
    t_frames = np.sort(rng.integers(0, hour, 51_000)).astype(np.int64)

    def truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = t / 1e9
        a = 0.05 * s  # a loop every ~2 minutes
        return 5 * np.sin(a), 1.5 * np.sin(2 * a), np.arctan2(np.sin(3 * a), np.cos(3 * a))
    x, y, yaw = truth(t_odo)
    tx, ty, tyaw = truth(t_frames)
    return {"t_odo": t_odo, "x": x, "y": y, "yaw": yaw, "t_frames": t_frames,
            "tx": tx, "ty": ty, "tyaw": tyaw}


def ours(d: dict[str, np.ndarray], t_bc: np.ndarray) -> tuple[np.ndarray, ...]:
    from youbotloc.dataset.build import camera_poses_2d
    from youbotloc.dataset.interpolate import interpolate_poses
    x, y, yaw, reason = interpolate_poses(d["t_frames"], d["t_odo"], d["x"], d["y"], d["yaw"],
                                          max_gap_ns=100_000_000)
    ok = reason == 0
    cx, cy, cyaw = camera_poses_2d(x[ok], y[ok], yaw[ok], t_bc)
    return x, y, yaw, cx


def pandas_nearest(d: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    import pandas as pd
    left = pd.DataFrame({"t": d["t_frames"]})
    right = pd.DataFrame({"t": d["t_odo"], "x": d["x"], "y": d["y"], "yaw": d["yaw"]})
    m = pd.merge_asof(left, right, on="t", direction="nearest", tolerance=100_000_000)
    return m["x"].to_numpy(), m["y"].to_numpy(), m["yaw"].to_numpy()


def best_of(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from youbotloc.youbot.kinematics import camera_in_base, mount_transform
    t_bc = camera_in_base((2.9496, 0.65, -1.85, 3.25, 2.9234),
                          mount_transform((0.0, 0.0, 0.1), (0.0, 0.0, 0.0)))
    d = make_data()
    print(f"one hour: {d['t_frames'].size} frames, {d['t_odo'].size} odometry samples")
    from youbotloc.dataset.interpolate import interpolate_poses
    t_interp = best_of(lambda: interpolate_poses(d["t_frames"], d["t_odo"], d["x"], d["y"],
                                                 d["yaw"], max_gap_ns=100_000_000), args.repeat)
    t_ours = best_of(lambda: ours(d, t_bc), args.repeat)
    t_pd = best_of(lambda: pandas_nearest(d), args.repeat)
    x, y, yaw, _ = ours(d, t_bc)
    px, py, pyaw = pandas_nearest(d)
    e_ours = np.hypot(x - d["tx"], y - d["ty"])
    e_pd = np.hypot(px - d["tx"], py - d["ty"])
    ey_ours = np.abs(np.angle(np.exp(1j * (yaw - d["tyaw"]))))
    ey_pd = np.abs(np.angle(np.exp(1j * (pyaw - d["tyaw"]))))
    print(f"youbotloc interpolate (pos, yaw, gaps):   {t_interp * 1e3:8.1f} ms")
    print(f"youbotloc interpolate + camera transform: {t_ours * 1e3:8.1f} ms")
    print(f"pandas.merge_asof nearest:               {t_pd * 1e3:8.1f} ms")
    print(f"ratio interpolate / pandas nearest: {t_interp / t_pd:.2f}x; with the camera "
          f"transform {t_ours / t_pd:.2f}x")
    print(f"position error vs truth: ours median {np.median(e_ours) * 1e6:.1f} um, "
          f"max {e_ours.max() * 1e3:.3f} mm; nearest median {np.median(e_pd) * 1e3:.3f} mm, "
          f"max {e_pd.max() * 1e3:.3f} mm")
    print(f"yaw error vs truth: ours max {math.degrees(ey_ours.max()):.4f} deg; "
          f"nearest max {math.degrees(ey_pd.max()):.4f} deg")


if __name__ == "__main__":
    main()
