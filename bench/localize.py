"""Benchmark: map-based geometric localization on the simulated lab, against the CNN.

    python bench/localize.py [--frames 1500] [--period 0.5] [--data DIR] [--threads 2]

In one run:
  * renders a stereo sim dataset along the shuttle route (both directions, 672 x 376 eyes,
    the project's time-block split) with ``youbotloc.localize.simdata`` (or reuses ``--data``);
  * builds the map from the fit rows (train + select): build time and size per 1000 frames;
  * localizes every test row as a single frame with no prior: median error, share within
    3 cm / 1 deg, wrong fixes accepted (> 0.3 m off), rejections by reason;
  * geometric localizations per second on one VGA eye with ``--threads`` OpenCV threads,
    beside the bare forward pass of the default network (``hybrid`` at 336 x 188, random
    weights) with as many torch threads, printed as a ratio; peak RSS.
Quick run: ``--frames 400`` (fewer places are revisited, so more rejections).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import rate

TARGETS = {"median_m": 0.01, "within_3cm_1deg": 0.95, "wrong_fix_rate": 0.005, "rate": 15.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1500)
    ap.add_argument("--period", type=float, default=0.5, help="seconds between frames")
    ap.add_argument("--data", type=Path, help="an existing stereo dataset (skips rendering)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=8.0, help="time per speed measurement")
    ap.add_argument("--ransac", default="ap3p", help="RANSAC method (ap3p, magsac, ...)")
    args = ap.parse_args(argv)

    import cv2
    import torch

    from youbotloc.dataset.format import Dataset
    from youbotloc.localize.config import LocalizerConfig
    from youbotloc.localize.evaluate import fix_stats, format_stats
    from youbotloc.localize.localizer import MapLocalizer
    from youbotloc.localize.map import build_map
    from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset
    from youbotloc.model.nets import build

    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="youbotloc-bench-localize-"))
    if args.data is None:
        t0 = time.perf_counter()
        data = make_sim_dataset(tmp / "sim", SimDataSpec(frames=args.frames,
                                                         period_s=args.period))
        print(f"rendered {args.frames} stereo frames (672x376, every {args.period:g} s of the "
              f"shuttle route) in {time.perf_counter() - t0:.0f} s: {data}")
    else:
        data = args.data
    ds = Dataset.open(data)
    split = ds.split("time_block")
    print(f"split time_block: {split.train.size} train, {split.select.size} select, "
          f"{split.test.size} test")
    info = build_map(ds, split.fit_rows, tmp / "map.npz", split_kind="time_block",
                     workers=args.threads)
    print(f"map: {info.keyframes} keyframes, {info.points} points from {info.frames} fit "
          f"frames; {info.mb_per_1000_frames:.1f} MB and {info.seconds_per_1000_frames:.0f} s "
          "build per 1000 frames")

    loc = MapLocalizer.open(info.path, expect_sha256=info.sha256,
                            config=LocalizerConfig(ransac_method=args.ransac))
    rows = split.test
    images = [cv2.imread(str(ds.image_path(int(i))), cv2.IMREAD_COLOR) for i in rows]
    c0 = time.process_time()
    w0 = time.perf_counter()
    fixes = [loc.localize(im) for im in images]
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    s = fix_stats(fixes, truth)
    print(f"accuracy on {rows.size} test rows, single frames, no prior:")
    print(format_stats(s))
    few = sum(1 for f in fixes if f.reason == "too_few_matches")
    print(f"({few} test frames had too few matches: mostly the blank end walls at the turns)")

    # speed: the same frames in a loop, one eye, OpenCV with --threads threads
    k = [0]

    def one() -> None:
        loc.localize(images[k[0] % len(images)])
        k[0] += 1

    geo = rate(one, args.seconds)
    net = build("hybrid", {}, (336, 188), pretrained=False).eval()
    x = torch.from_numpy(np.random.default_rng(0).standard_normal((1, 3, 188, 336),
                                                                   np.float32))
    with torch.inference_mode():
        net(x)
        cnn = rate(lambda: net(x), args.seconds)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    import os
    print(f"speed ({args.threads} threads, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs):")
    print(f"  geometric localization, 672x376: {geo:6.1f} /s   (accuracy pass: "
          f"{len(images) / wall:.1f} /s wall, {len(images) / cpu:.1f} /s per CPU-second)")
    print(f"  CNN forward pass (hybrid 336x188): {cnn:6.1f} /s   geometric / CNN = "
          f"{geo / cnn:.2f}")
    print(f"  peak RSS {rss_mb:.0f} MB")
    med = s["accepted_errors"].get("position_m", {}).get("median", float("nan"))
    checks = [
        ("geometric median <= 0.01 m", med <= TARGETS["median_m"], f"{med:.4f} m"),
        (">= 95 % within 3 cm and 1 deg", s["within_3cm_1deg"] >= TARGETS["within_3cm_1deg"],
         f"{100 * s['within_3cm_1deg']:.1f} %"),
        ("wrong fixes accepted <= 0.5 %", s["wrong_fix_rate"] <= TARGETS["wrong_fix_rate"],
         f"{100 * s['wrong_fix_rate']:.2f} %"),
        (">= 15 localizations/s", geo >= TARGETS["rate"], f"{geo:.1f} /s"),
    ]
    for name, ok, val in checks:
        print(f"target {name}: {val} -> {'met' if ok else 'NOT met'}")
    print(f"rejection rate {100 * s['rejection_rate']:.1f} %; files in {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
