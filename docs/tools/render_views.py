"""Render a picture of a views MCAP file (``evaluation.mcap``, ``run --mcap``): one localized
frame with its inlier matches and verdict, beside a top view of the map (points, keyframes),
the truth and each path's poses up to that frame's time.

It is drawn from the file's messages with matplotlib, not a screenshot of Foxglove (which
needs a display and app.foxglove.dev). Run from a checkout (it reads the file with the test
suite's independent reader, ``tests/views/mcap_io.py``)::

    python docs/tools/render_views.py demo-output/evaluation/evaluation.mcap docs/img/views.png
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from tests.views.mcap_io import decoded, planar, read_back

#: path -> (colour, label) as in the layout (deploy/foxglove/youbotloc.json)
PATHS = {"truth": ("#222222", "truth"), "cnn": ("#e0452f", "CNN"),
         "fix": ("#d4a600", "geometric fix"), "fused": ("#1f9d3a", "fused (fix, else fallback)")}
#: a gap in the truth longer than this is skipped time (the split's other blocks)
GAP_NS = 2_000_000_000


def pick_frame(got: dict[str, Any], at: int | None) -> int:
    """The log time of the frame to show: ``at`` (the n-th image), else the accepted frame
    with the most inliers in the middle half of the file."""
    times = [t for t, _ in decoded(got["/camera/image"])]
    if at is not None:
        return times[at]
    status = decoded(got.get("/localize/status", []))
    mid = [(s["inliers"], t) for t, s in status[len(status) // 4: 3 * len(status) // 4]
           if s["verdict"] in ("accepted", "fused")]
    return max(mid)[1] if mid else times[len(times) // 2]


def render(mcap: Path, out: Path, at: int | None = None, dpi: int = 80) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    got = read_back(mcap)
    t0 = pick_frame(got, at)
    img = next(m for t, m in decoded(got["/camera/image"]) if t == t0)
    rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR),
                       cv2.COLOR_BGR2RGB)
    marks = next((m for t, m in decoded(got.get("/localize/matches", [])) if t == t0), None)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.9), width_ratios=[1.0, 1.45])
    a.imshow(rgb)
    if marks is not None:
        for pts in marks.points:
            c = pts.outline_color
            a.scatter([p.x for p in pts.points], [p.y for p in pts.points], s=9,
                      facecolors="none", edgecolors=[(c.r, c.g, c.b)], linewidths=1.0)
        if marks.texts:
            a.set_title(marks.texts[0].text, fontsize=9)
    a.set_axis_off()

    cloud = decoded(got["/map/points"])[0][1] if "/map/points" in got else None
    if cloud is not None:
        xyz = np.frombuffer(cloud.data, np.float32).reshape(-1, 3)
        b.scatter(xyz[:, 0], xyz[:, 1], s=0.3, c="#9aa7b5", alpha=0.35, linewidths=0,
                  label="map points")
    if "/map/scene" in got:
        arrows = decoded(got["/map/scene"])[0][1].entities[0].arrows
        kx, ky, kyaw = zip(*(planar(ar.pose) for ar in arrows))
        b.quiver(kx, ky, np.cos(kyaw), np.sin(kyaw), color="#4a90e2", scale=60, width=0.002,
                 alpha=0.6, label="keyframes")
    lim = None
    for path, (colour, label) in PATHS.items():
        poses = [(t, planar(m.pose)) for t, m in decoded(got.get(f"/pose/{path}", []))
                 if t <= t0]
        if not poses:
            continue
        xy = np.array([p[:2] for _, p in poses])
        if path == "truth":  # a line per stretch of frames (not across the skipped time)
            ts = np.array([t for t, _ in poses])
            cuts = np.flatnonzero(np.diff(ts) > GAP_NS) + 1
            for k, part in enumerate(np.split(xy, cuts)):
                b.plot(part[:, 0], part[:, 1], "-", lw=0.9, color=colour,
                       label=label if k == 0 else None)
            lim = (xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0)
        else:
            b.scatter(xy[:, 0], xy[:, 1], s=4, color=colour, label=label, alpha=0.7,
                      linewidths=0)
        t_last, (x, y, yaw) = poses[-1]
        if t_last == t0:  # this frame's pose: an arrow along its heading
            b.annotate("", (x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw)), (x, y),
                       arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 2.0})
    if lim is not None:
        b.set_xlim(lim[0][0], lim[1][0])
        b.set_ylim(lim[0][1], lim[1][1])
    b.set_aspect("equal", adjustable="box")
    b.set_xlabel("x (m)")
    b.set_ylabel("y (m)")
    b.set_title(f"map, truth and poses up to this frame ({mcap.name})", fontsize=9)
    b.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=6,
             markerscale=2, frameon=False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mcap", type=Path)
    p.add_argument("out", type=Path, help="the picture (.png)")
    p.add_argument("--frame", type=int, help="the n-th image of the file (default: the accepted "
                                             "frame with the most inliers, mid-file)")
    p.add_argument("--dpi", type=int, default=80)
    args = p.parse_args()
    render(args.mcap, args.out, args.frame, args.dpi)
    print(f"{args.out}: {args.out.stat().st_size / 1000:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
