"""Inference latency per frame at batch 1: torch against onnxruntime (CPU here).

    python bench/inference.py [--arch thesis cnn_bn efficientnet_lite0] [--input-size 336x188]

For each architecture a model file is built (random weights: latency does not depend on them),
exported to ONNX, and timed: preprocessing (resize + normalise a 672x376 BGR frame), torch
forward and onnxruntime forward, median over ``--runs`` after a warm-up. Prints the ratio
torch / onnxruntime.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import median_ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", nargs="+", default=["thesis", "cnn_bn", "efficientnet_lite0"])
    ap.add_argument("--input-size", default="336x188")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import numpy as np
    import onnxruntime as ort
    import torch
    torch.set_num_threads(args.threads)
    from youbotloc.model.export import INPUT_NAME, export_onnx
    from youbotloc.model.io import ModelMeta, save_model
    from youbotloc.model.nets import build, default_normalisation, lite0_available
    from youbotloc.model.preprocess import preprocess
    from youbotloc.types import parse_size
    w, h = parse_size(args.input_size)
    frame = np.random.default_rng(0).integers(0, 255, (376, 672, 3), dtype=np.uint8)
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    print(f"batch 1, input {w}x{h}, {args.threads} threads, median of {args.runs} runs")
    print(f"{'architecture':<20} {'preproc ms':>10} {'torch ms':>9} {'onnxrt ms':>9} "
          f"{'torch/ort':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for arch in args.arch:
            if arch == "efficientnet_lite0" and lite0_available():
                print(f"{arch:<20} skipped: {lite0_available()}")
                continue
            mean, std = default_normalisation(arch)
            meta = ModelMeta(architecture=arch, input_width=w, input_height=h, mean=mean,
                             std=std)
            net = build(arch, {}, (w, h)).eval()
            pt = save_model(Path(tmp) / f"{arch}.pt", net, meta)
            onnx_path = export_onnx(pt, Path(tmp) / f"{arch}.onnx").path
            sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
            x = preprocess(frame, meta)[None]
            xt = torch.from_numpy(x)
            t_pre = median_ms(lambda m=meta: preprocess(frame, m), args.runs)
            with torch.inference_mode():
                t_torch = median_ms(lambda n=net, t=xt: n(t), args.runs)
            t_ort = median_ms(lambda s=sess, a=x: s.run(None, {INPUT_NAME: a}), args.runs)
            print(f"{arch:<20} {t_pre:10.2f} {t_torch:9.2f} {t_ort:9.2f} "
                  f"{t_torch / t_ort:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
