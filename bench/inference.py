"""Inference latency per frame at batch 1: torch against onnxruntime fp32 and int8 (CPU here).

    python bench/inference.py [--arch thesis cnn_bn efficientnet_lite0] [--input-size 336x188]

For each architecture a model file is built (random weights: latency does not depend on them),
exported to ONNX and quantized to int8 (``youbotloc.model.quantize``, the ``export:`` defaults,
calibrated on 16 generated frames: fine for timing, not for accuracy), and timed:
preprocessing (resize + normalise a 672x376 BGR frame), torch forward, onnxruntime fp32 forward
and int8 forward, the median over ``--runs`` after a warm-up. The two onnxruntime sessions are
timed in alternating slices (``--rounds``), so a shared machine's load falls on both alike.
Prints the ratios torch / onnxruntime and onnxruntime fp32 / int8.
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
    ap.add_argument("--rounds", type=int, default=3,
                    help="alternating fp32 / int8 slices of --runs each")
    args = ap.parse_args()

    import numpy as np
    import onnxruntime as ort
    import torch
    torch.set_num_threads(args.threads)
    from youbotloc.model.export import INPUT_NAME, export_onnx
    from youbotloc.model.io import ModelMeta, save_model
    from youbotloc.model.nets import build, default_normalisation, lite0_available
    from youbotloc.model.preprocess import preprocess
    from youbotloc.model.quantize import quantize_for_timing
    from youbotloc.types import parse_size
    w, h = parse_size(args.input_size)
    frame = np.random.default_rng(0).integers(0, 255, (376, 672, 3), dtype=np.uint8)
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    print(f"batch 1, input {w}x{h}, {args.threads} threads, median of {args.runs} runs")
    print(f"{'architecture':<20} {'preproc ms':>10} {'torch ms':>9} {'onnxrt ms':>9} "
          f"{'int8 ms':>8} {'torch/ort':>9} {'ort/int8':>8}")
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # as the runtime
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
            rng = np.random.default_rng(1)
            calib = np.stack([preprocess(rng.integers(0, 255, frame.shape, dtype=np.uint8),
                                         meta) for _ in range(16)])
            int8 = quantize_for_timing(pt, Path(tmp) / f"{arch}.int8.onnx", calib)
            sess8 = ort.InferenceSession(str(int8), so, providers=["CPUExecutionProvider"])
            x = preprocess(frame, meta)[None]
            xt = torch.from_numpy(x)
            t_pre = median_ms(lambda m=meta: preprocess(frame, m), args.runs)
            with torch.inference_mode():
                t_torch = median_ms(lambda n=net, t=xt: n(t), args.runs)
            fp, i8 = [], []
            for _ in range(args.rounds):
                fp.append(median_ms(lambda s=sess, a=x: s.run(None, {INPUT_NAME: a}), args.runs))
                i8.append(median_ms(lambda s=sess8, a=x: s.run(None, {INPUT_NAME: a}),
                                    args.runs))
            t_ort, t_8 = float(np.median(fp)), float(np.median(i8))
            print(f"{arch:<20} {t_pre:10.2f} {t_torch:9.2f} {t_ort:9.2f} {t_8:8.2f} "
                  f"{t_torch / t_ort:9.2f} {t_ort / t_8:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
