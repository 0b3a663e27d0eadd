"""Training throughput: the real data pipeline against the same steps on tensors in memory.

    python bench/train.py [--dataset DIR] [--arch thesis] [--input-size 168x94] [--steps 30]

Without ``--dataset`` a ray-cast dataset of 400 frames is generated in a temporary folder.
Prints the cold decode rate (JPEG/PNG -> resized uint8), then images/s for (a) the pipeline
``youbotloc train`` uses (cached uint8 frames -> DataLoader -> device -> normalise [-> augment])
and (b) forward/backward on pre-normalised tensors already on the device, and their ratio
(1.0 means the data pipeline keeps the model fully busy).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, cast

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset")
    ap.add_argument("--arch", default="thesis")
    ap.add_argument("--input-size", default="168x94")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--augment", action="store_true")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds; best kept")
    args = ap.parse_args()

    import numpy as np
    import torch
    torch.set_num_threads(args.threads)
    tmp = tempfile.TemporaryDirectory(prefix="youbotloc-bench-")
    os.environ.setdefault("YOUBOTLOC_CACHE", str(Path(tmp.name) / "cache"))
    from youbotloc.dataset.format import Dataset
    from youbotloc.model.data import Augment, FrameSet, load_frames, to_input
    from youbotloc.model.loss import loss_weights, pose_loss
    from youbotloc.model.nets import build, default_normalisation
    from youbotloc.model.preprocess import encode_labels
    from youbotloc.model.train import pick_device

    if args.dataset:
        root = Path(args.dataset)
    else:
        from tests.fakes.pose_images import write_dataset
        root = write_dataset(Path(tmp.name) / "ds", n=400, width=336, height=188, fps=5.0,
                             speed=0.6)
    ds = Dataset.open(root)
    from youbotloc.types import parse_size
    w, h = parse_size(args.input_size)
    dev = pick_device("auto")
    t0 = time.perf_counter()
    frames = load_frames(ds, w, h, cache=True)
    t_decode = time.perf_counter() - t0
    t0 = time.perf_counter()
    frames = load_frames(ds, w, h, cache=True)
    t_cached = time.perf_counter() - t0
    lab = ds.labels
    targets = encode_labels(lab["x_m"], lab["y_m"], lab["yaw_deg"], "degrees")
    mean, std = default_normalisation(args.arch)
    net = build(args.arch, {}, (w, h)).to(dev).train()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    lw = torch.from_numpy(loss_weights(3)).to(dev)
    n_img = args.steps * args.batch_size

    def step(x: torch.Tensor, y: torch.Tensor) -> None:
        loss = pose_loss(net(x), y, lw)
        opt.zero_grad()
        loss.backward()
        opt.step()

    rows = np.arange(len(ds))
    fs = FrameSet(frames, targets, rows)
    aug = Augment(0.25, 0.25, 0.04, 0.05, seed=0) if args.augment else None
    print(f"{n_img} images per round, {args.rounds} rounds", file=sys.stderr)
    order = np.random.default_rng(0).permutation(len(fs))
    order = np.resize(order, n_img).tolist()
    # warm-up
    xb = torch.from_numpy(np.array(frames[: args.batch_size])).to(dev)
    step(to_input(xb, mean, std), torch.from_numpy(targets[: args.batch_size]).to(dev))

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    def run_pipeline() -> float:
        loader: Any = torch.utils.data.DataLoader(cast(Any, fs), batch_size=args.batch_size,
                                                  sampler=order, num_workers=args.workers,
                                                  pin_memory=dev.type == "cuda")
        t0 = time.perf_counter()
        for xb, yb in loader:
            step(to_input(xb.to(dev, non_blocking=True), mean, std, aug), yb.to(dev))
        sync()
        return time.perf_counter() - t0

    mem_x = to_input(torch.from_numpy(np.array(frames[: args.batch_size])).to(dev), mean, std)
    mem_y = torch.from_numpy(targets[: args.batch_size]).to(dev)

    def run_memory() -> float:
        t0 = time.perf_counter()
        for _ in range(args.steps):
            step(mem_x, mem_y)
        sync()
        return time.perf_counter() - t0

    # alternate the two and keep each one's fastest round: robust to a shared, busy machine
    t_pipe, t_mem = np.inf, np.inf
    for _ in range(args.rounds):
        t_pipe = min(t_pipe, run_pipeline())
        t_mem = min(t_mem, run_memory())

    print(f"device {dev}, {args.arch} at {w}x{h}, batch {args.batch_size}, {args.steps} steps, "
          f"{len(ds)} frames from {root}")
    print(f"decode + resize (cold, threads): {len(ds) / t_decode:8.0f} frames/s")
    print(f"frame cache reload:              {len(ds) / max(t_cached, 1e-9):8.0f} frames/s")
    print(f"real pipeline{' + augment' if aug else ''}:  {n_img / t_pipe:8.1f} images/s")
    print(f"tensors in memory:               {n_img / t_mem:8.1f} images/s")
    print(f"ratio pipeline / in-memory:      {t_mem / t_pipe:8.2f}")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
