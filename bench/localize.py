"""Benchmark: map-based geometric localization, with gates calibrated on the data, on the
simulated lab or an RGB-D dataset, against the conservative gates, the thumbnail lookup and
the CNN forward pass.

    python bench/localize.py [--frames 1500] [--period 0.5]       # the simulated lab
    python bench/localize.py --data DATASET                        # any dataset with a split
    python bench/localize.py --rgbd 1000                           # a generated real-like
                                                                   # RGB-D sequence (640x480)

In one run:
  * the dataset: rendered (sim: stereo 672 x 376 along the shuttle route, both directions),
    generated and imported (``--rgbd``: a hand-held Kinect-like sequence with depth noise,
    holes, misregistration, lens distortion, blur and exposure steps, imported with its
    calibration through ``youbotloc dataset import``'s own code), or ``--data``;
  * the map from the split's fit rows, its gates calibrated on the select rows (the
    calibration's counts and gates printed), keyframes and size per 1000 frames;
  * every test row localized as a single frame with no prior, with the calibrated gates and
    with the conservative ones on the same map: fixes, wrong fixes (> 0.3 m), errors, the
    published pose (fix, else the retrieval fallback) against the 32x24 thumbnail lookup of
    the fit rows;
  * speed: localizations per second counting rejected frames (median and p95 per query),
    beside the bare forward pass of the default network (``hybrid`` 336 x 188, random
    weights) with as many threads, printed as a ratio; peak RSS.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import rate

TARGETS = {"within_3cm_1deg": 0.95, "wrong_fix_rate": 0.005, "rate": 15.0}
PATTERN_RGBD = "train:140,select:20,skip:10,test:30"


def make_rgbd(tmp: Path, frames: int) -> Path:
    """A generated real-like RGB-D sequence, imported as a dataset with its calibration."""
    from tests.fakes.rgbd_scene import write_rgbd_sequence
    from youbotloc.dataset.importer import import_dataset

    t0 = time.perf_counter()
    seq = write_rgbd_sequence(tmp / "tum", frames)
    print(f"generated {frames} RGB-D frames ({seq.width}x{seq.height}, hand-held, depth "
          f"noise, holes, misregistration, distortion, blur, exposure steps) in "
          f"{time.perf_counter() - t0:.0f} s")
    import_dataset(tmp / "ds", tum_rgbd=seq.root, intrinsics=seq.intrinsics,
                   distortion=seq.distortion, t_color_depth=seq.t_color_depth,
                   split_pattern=PATTERN_RGBD, plot=False)
    return tmp / "ds"


def lookup(ds: Any, fit: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The 32x24 thumbnail lookup's poses (x_m, y_m, yaw_deg) for ``rows``."""
    import cv2

    from youbotloc.evaluate.metrics import lookup_baseline, thumbnails
    from youbotloc.images import read_image

    def thumbs(r: np.ndarray) -> np.ndarray:  # one image at a time: no frame stack in memory
        return np.concatenate([thumbnails(cv2.cvtColor(read_image(ds.image_path(int(i))),
                                                       cv2.COLOR_BGR2RGB)[None])
                               for i in r])
    lab = ds.labels
    pose = np.stack([lab["x_m"][fit], lab["y_m"][fit], lab["yaw_deg"][fit]], axis=1)
    return lookup_baseline(thumbs(fit), pose, thumbs(rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1500, help="sim frames to render")
    ap.add_argument("--period", type=float, default=0.5, help="seconds between sim frames")
    ap.add_argument("--data", type=Path, help="an existing dataset (skips rendering)")
    ap.add_argument("--rgbd", type=int, metavar="N", help="generate and import N real-like "
                                                          "RGB-D frames")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=8.0, help="time per speed measurement")
    args = ap.parse_args(argv)

    import cv2
    import torch

    from youbotloc.config.localize import Gates, LocalizerConfig
    from youbotloc.config.parse import to_plain
    from youbotloc.dataset.format import Dataset
    from youbotloc.evaluate.map import fix_stats, format_stats
    from youbotloc.geometry import position_error_m, yaw_error_deg
    from youbotloc.images import read_image
    from youbotloc.localize.calibrate import describe
    from youbotloc.localize.localizer import MapLocalizer
    from youbotloc.localize.map import build_map
    from youbotloc.localize.simdata import SimDataSpec, make_sim_dataset
    from youbotloc.model.nets import build

    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="youbotloc-bench-localize-"))
    if args.data is not None:
        data = args.data
    elif args.rgbd:
        data = make_rgbd(tmp, args.rgbd)
    else:
        t0 = time.perf_counter()
        data = make_sim_dataset(tmp / "sim", SimDataSpec(frames=args.frames,
                                                         period_s=args.period))
        print(f"rendered {args.frames} stereo frames (672x376, every {args.period:g} s of the "
              f"shuttle route) in {time.perf_counter() - t0:.0f} s: {data}")
    ds = Dataset.open(data)
    split = ds.split("time_block")
    print(f"split time_block: {split.train.size} train, {split.select.size} select, "
          f"{split.test.size} test")
    info = build_map(ds, split.fit_rows, tmp / "map.npz", split_kind="time_block",
                     workers=args.threads, select_rows=split.select)
    print(f"map: {info.keyframes} keyframes ({info.keyframes_per_1000_frames:.0f} per 1000 "
          f"fit frames), {info.points} points from {info.frames} fit frames; "
          f"{info.mb_per_1000_frames:.1f} MB and {info.seconds_per_1000_frames:.0f} s build "
          "per 1000 frames (calibration included)")
    for line in describe(info.calibration):
        print(line)

    rows = split.test
    images = [read_image(ds.image_path(int(i))) for i in rows]
    lab = ds.labels
    truth = np.stack([lab["x_m"][rows], lab["y_m"][rows], lab["yaw_deg"][rows]], axis=1)
    lk = lookup(ds, split.fit_rows, rows)
    lk_pos = position_error_m(lk[:, :2], truth[:, :2])
    print(f"32x24 thumbnail lookup of the fit rows on the {rows.size} test rows: position mean "
          f"{lk_pos.mean():.4f} m, yaw mean {yaw_error_deg(lk[:, 2], truth[:, 2]).mean():.2f} "
          "deg")
    results: dict[str, dict[str, Any]] = {}
    locs = {"calibrated": MapLocalizer.open(info.path, expect_sha256=info.sha256),
            "conservative": MapLocalizer.open(info.path, config=LocalizerConfig(
                **to_plain(Gates())))}
    for name, loc in locs.items():
        fixes = [loc.localize(im) for im in images]
        s = fix_stats(fixes, truth)
        ms = np.array([f.compute_ms for f in fixes])
        results[name] = s
        print(f"== {name} gates ({', '.join(f'{k} {v:g}' for k, v in to_plain(loc.gates).items())}"
              f"), {rows.size} test rows, single frames, no prior:")
        print(format_stats(s))
        pub = s["published"]["errors"].get("position_m", {}).get("mean", float("nan"))
        print(f"published pose mean {pub:.4f} m vs lookup {lk_pos.mean():.4f} m: "
              f"{'better' if pub <= lk_pos.mean() else 'WORSE'} ({lk_pos.mean() / pub:.1f}x); "
              f"per query median {np.median(ms):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms")

    # speed: the same frames in a loop, rejected ones counted
    loc = locs["calibrated"]
    k = [0]

    def one() -> None:
        loc.localize(images[k[0] % len(images)])
        k[0] += 1

    c0 = time.process_time()
    k0 = k[0]
    geo = rate(one, args.seconds)
    geo_cpu = (k[0] - k0) / max(time.process_time() - c0, 1e-9)
    net = build("hybrid", {}, (336, 188), pretrained=False).eval()
    x = torch.from_numpy(np.random.default_rng(0).standard_normal((1, 3, 188, 336),
                                                                   np.float32))
    with torch.inference_mode():
        net(x)
        c0 = time.process_time()
        cnn = rate(lambda: net(x), args.seconds)
        cnn_cpu = cnn * args.seconds / max(time.process_time() - c0, 1e-9)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    h, w = images[0].shape[:2]
    print(f"speed ({args.threads} threads, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs):")
    print(f"  geometric localization, {w}x{h}, calibrated gates, rejected frames counted: "
          f"{geo:6.1f} /s ({geo_cpu:.1f} per CPU-second, both threads counted)")
    print(f"  CNN forward pass (hybrid 336x188): {cnn:6.1f} /s ({cnn_cpu:.1f} per CPU-second)"
          f"   geometric / CNN = {geo / cnn:.2f} (per CPU-second {geo_cpu / cnn_cpu:.2f})")
    print(f"  peak RSS {rss_mb:.0f} MB")
    s = results["calibrated"]
    pub = s["published"]["errors"].get("position_m", {}).get("mean", float("nan"))
    pub_yaw = s["published"]["errors"].get("yaw_deg", {}).get("mean", float("nan"))
    acc = s["accepted_errors"]
    sim = args.rgbd is None and args.data is None
    checks = [
        (">= 95 % of test rows fixed", 1 - s["rejection_rate"] >= 0.95,
         f"{100 * (1 - s['rejection_rate']):.1f} %"),
    ]
    if sim:
        checks.append((">= 95 % within 3 cm and 1 deg",
                       s["within_3cm_1deg"] >= TARGETS["within_3cm_1deg"],
                       f"{100 * s['within_3cm_1deg']:.1f} %"))
    else:  # the real-data targets
        am = acc.get("position_m", {}).get("mean", float("nan"))
        ay = acc.get("yaw_deg", {}).get("mean", float("nan"))
        checks += [("accepted fixes <= 0.015 m and 1.0 deg mean", am <= 0.015 and ay <= 1.0,
                    f"{am:.4f} m, {ay:.2f} deg"),
                   ("published pose <= 0.02 m and 1.0 deg mean", pub <= 0.02 and pub_yaw <= 1.0,
                    f"{pub:.4f} m, {pub_yaw:.2f} deg")]
    checks += [
        ("wrong fixes accepted <= 0.5 %", s["wrong_fix_rate"] <= TARGETS["wrong_fix_rate"],
         f"{100 * s['wrong_fix_rate']:.2f} %"),
        ("published pose never worse than the lookup", pub <= lk_pos.mean(),
         f"{pub:.4f} vs {lk_pos.mean():.4f} m"),
        (">= 15 localizations/s", geo >= TARGETS["rate"], f"{geo:.1f} /s"),
    ]
    for name, ok, val in checks:
        print(f"target {name}: {val} -> {'met' if ok else 'NOT met'}")
    print(f"files in {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
