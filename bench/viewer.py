"""Benchmark: what the live Foxglove viewer costs the runtime's pose rate.

    python bench/viewer.py [--seconds 24] [--rounds 3] [--no-map]

One process runs the real :class:`youbotloc.infer.runtime.Runtime` on the real clock: frames
the simulated ZED rendered (672x376) from a camera at 30 fps, the thesis network at 336x188 on
onnxruntime, fusion with odometry at 50 Hz (a base driving a line), and (unless ``--no-map``)
the map localizer on its own thread against a stereo map of the same frames, so every topic has
work: images with their inlier matches, candidates, status, poses, trails, TF, STATUS. Three
modes, interleaved in slices so a shared machine's load falls on all of them alike:

* ``none``: no viewer (the baseline);
* ``viewer``: ``runtime.viewer`` serving on localhost, no client;
* ``client``: the same with a Foxglove WebSocket client in another process, subscribed to every
  topic and reading all it is sent.

Printed: CNN poses per second and geometric localizations per second of each mode (median of
its slices), their ratio to the baseline (also the median of each round's ratio to the
baseline slice beside it), the process's CPU time per pose (what other processes' load moves
least) and the views thread's share of a core; the target is a client costing at most 5 % of
the pose rate (ratio >= 0.95). Also the messages the client got and the work the viewer
dropped (newest wins).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FPS = 30.0
MODES = ("none", "viewer", "client")


def client(port: int) -> None:
    """Subscribe to every topic, read until stdin closes, print what arrived."""
    import threading

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol
    n, nbytes, done = 0, 0, threading.Event()

    def wait_stdin() -> None:
        sys.stdin.read()
        done.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")]) as ws:
        channels: list[int] = []
        while not done.is_set():
            try:
                m = ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(m, str):
                op = json.loads(m)
                if op["op"] == "advertise":
                    new = [c["id"] for c in op["channels"]]
                    subs = [{"id": len(channels) + i, "channelId": c} for i, c in enumerate(new)]
                    channels += new
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    print("subscribed", flush=True)
            else:
                n += 1
                nbytes += len(m)
    print(json.dumps({"messages": n, "bytes": nbytes}), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=24.0,
                    help="live time per mode, split into --rounds slices (24)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-map", action="store_true", help="without the map localizer")
    ap.add_argument("--client", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client(args.client)
        return 0
    import logging
    logging.getLogger("youbotloc").setLevel(logging.ERROR)  # the random network's refused fixes

    from bench._timing import ThreadCpu, process_cpu_s
    from bench.runtime import prepare
    from tests.infer.conftest import LineBase, NumberedCamera
    from youbotloc.clock import MonotonicClock
    from youbotloc.config import loads_config
    from youbotloc.config.runtime import ViewerConfig
    from youbotloc.infer.backends import open_model
    from youbotloc.infer.notify import Notifier
    from youbotloc.infer.runtime import Runtime
    from youbotloc.localize.localizer import MapLocalizer
    from youbotloc.views.writer import LiveViewer

    with tempfile.TemporaryDirectory() as d:
        _, onnx_path, frames_path, map_path = prepare(Path(d), 24, with_map=not args.no_map)
        eyes = list(np.load(frames_path)["frames"])
        model = open_model(onnx_path, backend="onnxruntime", device="cpu")
        loc = MapLocalizer.open(map_path) if map_path else None
        vc = ViewerConfig()
        loc_yaml = (f"  localizer: {{enabled: true, map: {map_path}}}\n" if map_path else "")
        cfg = loads_config("runtime:\n  pose_guard: {mode: off}\n  fusion: {odom_rate_hz: 50}\n"
                           "  status_interval_s: 1\n" + loc_yaml, "bench.yaml")
        slice_s = max(2.0, args.seconds / args.rounds)
        runs: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
        for _ in range(args.rounds):
            for mode in MODES:
                clock = MonotonicClock()
                cam = NumberedCamera(clock, FPS, images=eyes * 1000)
                base = LineBase(0.3, clock)
                views = LiveViewer(vc, port=0) if mode != "none" else None
                proc = None
                if views is not None and mode == "client":
                    proc = subprocess.Popen([sys.executable, __file__, "--client",
                                             str(views.port)], stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, text=True)
                    assert proc.stdout is not None
                    proc.stdout.readline()  # subscribed
                    deadline = time.monotonic() + 5
                    while not views.wants("/camera/image") and time.monotonic() < deadline:
                        time.sleep(0.01)
                if views is not None and loc is not None:
                    views.on_map(loc.geometry())
                rt = Runtime(cfg, clock, model, cam, [], base=base, fusion=True, localizer=loc,
                             notifier=Notifier({}), views=views)
                c0 = process_cpu_s()
                with ThreadCpu() as cpu:
                    s = rt.run(seconds=slice_s)
                cpu_s = process_cpu_s() - c0
                got: dict[str, Any] = {}
                if proc is not None:
                    out, _ = proc.communicate("", timeout=10)
                    got.update(json.loads(out.strip().splitlines()[-1]))
                if views is not None:
                    views.finish()
                    got["dropped"] = sum(views.dropped.values())
                    got["sent"] = sum(views.sent.values())
                runs[mode].append({"fps": s.fps, "geo": s.geometric_rate_hz,
                                   "cpu_ms": 1e3 * cpu_s / max(s.poses, 1),
                                   "views": cpu.cores().get("views", 0.0), **got})
        if loc is not None:
            loc.close()
    print(f"runtime: {FPS:.0f} fps camera, 672x376 frames, thesis network 336x188 on "
          f"{model.backend.describe()}, fusion at 50 Hz, "
          f"{'map localizer on' if map_path else 'no map'}; viewer defaults (JPEG "
          f"{vc.jpeg_rate_hz:g}/s q{vc.jpeg_quality}, trails of {vc.trail_length}); "
          f"{len(os.sched_getaffinity(0))} CPUs, load {os.getloadavg()[0]:.2f}; "
          f"{args.rounds} slices of {slice_s:.0f} s per mode")
    base_fps = float(np.median([r["fps"] for r in runs["none"]]))
    base_geo = float(np.median([r["geo"] for r in runs["none"]]))
    for mode in MODES:
        rs = runs[mode]
        fps = float(np.median([r["fps"] for r in rs]))
        geo = float(np.median([r["geo"] for r in rs]))
        # each slice against the baseline slice of the same round
        paired = [r["fps"] / b["fps"] for r, b in zip(rs, runs["none"]) if b["fps"] > 0]
        per_round = " ".join(f"{x:.3f}" for x in paired)
        slices = " ".join(f"{r['fps']:.1f}" for r in rs)
        cpu_ms = float(np.median([r["cpu_ms"] for r in rs]))
        base_cpu = float(np.median([r["cpu_ms"] for r in runs["none"]]))
        line = (f"{mode:<7}: {fps:6.1f} poses/s = {fps / base_fps:.3f} of no viewer, paired "
                f"median {float(np.median(paired)):.3f} (per round {per_round}; slices "
                f"{slices}); process CPU {cpu_ms:.1f} ms per pose = {cpu_ms / base_cpu:.3f}, "
                f"views thread {float(np.median([r['views'] for r in rs])):.3f} cores")
        if map_path:
            line += f"; geometric {geo:.1f}/s = {geo / base_geo:.3f}" if base_geo else ""
        if mode != "none":
            line += (f"; viewer sent {int(np.median([r['sent'] for r in rs]))} messages, "
                     f"dropped {int(np.median([r['dropped'] for r in rs]))}")
        if mode == "client":
            line += (f"; the client read {int(np.median([r['messages'] for r in rs]))} "
                     f"messages, {np.median([r['bytes'] for r in rs]) / 1e6:.1f} MB per slice")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
