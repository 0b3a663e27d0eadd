"""Accuracy benchmark: the demo pipeline with larger settings, on the simulated lab.

Records a long stereo session on the simulated youBot (virtual time, the youBot PC's clock
corrected by timesync), builds a ground-truth dataset moved to the camera and a stereo map from
the split's fit rows, and for each architecture trains, evaluates the CNN and the map localizer
on the time-block split's test rows (beside the 32x24 thumbnail lookup) and runs the live
runtime with CNN + map + fusion (``--no-map``: the CNN alone, fusion on and off). Prints mean
and median position and yaw errors of every path next to the thesis's published results.

    python bench/accuracy.py                       # about 35 min on a 2-core CPU
    python bench/accuracy.py --minutes 20 --size 160x90 --epochs 10 --arch thesis
    python bench/accuracy.py --size 336x188 --epochs 30   # the thesis's input size: hours

The same seed gives the same recording for every architecture (it is re-recorded per run, so
each run is a complete, independent demo folder).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

from youbotloc.demo import DemoSettings, run_demo

THESIS = [
    ("thesis: office simulation (random split)", 0.076, 2.4),
    ("thesis: lab simulation (random split)", 0.17, 3.7),
    ("thesis: real lab, 17,228 frames (random split)", 0.049, 1.4),
    ("RTAB-Map on the real lab", 0.057, 0.96),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="virtual minutes recorded")
    ap.add_argument("--fps", type=float, default=1.25, help="camera rate while recording")
    ap.add_argument("--size", default="160x90", help="network input WxH (thesis: 336x188)")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--arch", default="thesis,hybrid",
                    help="comma-separated architectures (thesis, cnn_bn, hybrid, ...)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/youbotloc-accuracy"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-map", action="store_true", help="the CNN-only pipeline")
    ap.add_argument("--scale", type=float, default=None,
                    help="simulated camera render scale (1.0: 672x376 per eye)")
    args = ap.parse_args(argv)
    from youbotloc.types import parse_size
    w, h = parse_size(args.size)
    rows = []
    t_all = time.monotonic()
    for arch in args.arch.split(","):
        settings = dataclasses.replace(
            DemoSettings.accuracy(), record_s=args.minutes * 60.0, fps=args.fps,
            input_width=w, input_height=h, epochs=args.epochs, architecture=arch,
            augment=arch != "thesis", batch_size=16, seed=args.seed,
            localizer=not args.no_map)
        if args.scale is not None:
            settings = dataclasses.replace(settings, camera_scale=args.scale)
        out = args.out / f"{arch}-{w}x{h}"
        t0 = time.monotonic()
        rep = run_demo(out, settings, overwrite=True, log=sys.stderr)
        rows.append((arch, rep, time.monotonic() - t0))

    print(f"\nsimulated lab, {args.minutes:.0f} min at {args.fps:g} fps, input {w}x{h}, "
          f"time-block split; {platform.processor() or platform.machine()}, "
          f"total {time.monotonic() - t_all:.0f} s")
    print(f"{'':<48} {'mean pos':>9} {'median':>8} {'mean yaw':>9} {'median':>7}")

    def line(label: str, m: dict) -> None:
        print(f"{label:<48} {m['position_m']['mean']:>8.3f}m {m['position_m']['median']:>7.3f}m"
              f" {m['yaw_deg']['mean']:>8.1f}° {m['yaw_deg']['median']:>6.1f}°")

    for arch, rep, secs in rows:
        ev = rep.evaluation
        line(f"{arch}: model ({secs:.0f} s in all)", ev["model"])
        lk = ev["baselines"].get("lookup_thumbnails_32x24")
        if lk:
            line(f"{arch}: thumbnail lookup, same split", lk)
            ratio = lk["position_m"]["mean"] / max(ev["model"]["position_m"]["mean"], 1e-9)
            print(f"{'':<48} model beats the lookup by {ratio:.2f}x in mean position")
        for name, e in rep.offline.items():
            if name != "CNN":
                print(f"{f'{arch}: {name}':<48} {e.pos_mean_m:>8.3f}m {e.pos_median_m:>7.3f}m "
                      f"{e.yaw_mean_deg:>8.2f}°   ({e.coverage:.0%} of frames)")
        for le in rep.live:
            mode = "CNN + map + fusion" if le.localizer else \
                f"fusion {'on' if le.fusion else 'off'}"
            label = f"{arch}: live {le.source}, {mode}"
            print(f"{label:<48} {le.pos_mean_m:>8.3f}m {le.pos_median_m:>7.3f}m "
                  f"{le.yaw_mean_deg:>8.1f}°")
    for label, pos, yaw in THESIS:
        print(f"{label:<48} {pos:>8.3f}m {'':>8} {yaw:>8.1f}°")
    summary = {arch: {"evaluation": rep.evaluation["model"],
                      "lookup": rep.evaluation["baselines"].get("lookup_thumbnails_32x24"),
                      "offline": {k: dataclasses.asdict(v) for k, v in rep.offline.items()},
                      "live": [dataclasses.asdict(le) for le in rep.live],
                      "live_summary": rep.live_summary, "seconds": secs}
               for arch, rep, secs in rows}
    (args.out / "accuracy.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
