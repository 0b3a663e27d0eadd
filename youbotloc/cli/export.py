"""``youbotloc export MODEL --onnx [OUT]``: ONNX for the Jetson, checked against torch."""

from __future__ import annotations

import argparse
from pathlib import Path

from youbotloc.cli.common import number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="export a model to ONNX (for onnxruntime / TensorRT on the Jetson)",
        description="Write MODEL as ONNX with its metadata in metadata_props['youbotloc_meta'] "
                    "and check onnxruntime's outputs against torch.")
    p.add_argument("model", help="model file (.pt)")
    p.add_argument("--onnx", nargs="?", const="", metavar="OUT", required=True,
                   help="write ONNX (default name: MODEL with .onnx)")
    p.add_argument("--opset", type=number(int, min=7, max=30), default=17,
                   help="ONNX opset (default 17)")
    p.add_argument("--atol", type=number(float, gt=0, max=1e6), default=1e-2,
                   help="largest allowed |torch - onnxruntime| (cm / deg)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from youbotloc.model.export import export_onnx
    out = Path(args.onnx) if args.onnx else Path(args.model).with_suffix(".onnx")
    res = export_onnx(args.model, out, opset=args.opset, check=not args.no_check,
                      atol=args.atol, overwrite=args.overwrite)
    diff = "not checked" if res.max_abs_diff is None else f"max |torch - onnxruntime| " \
                                                          f"{res.max_abs_diff:.2e}"
    print(f"wrote {res.path} (opset {res.opset}, {diff})")
    print("TensorRT on the Jetson: onnxruntime with TensorrtExecutionProvider, or "
          f"trtexec --onnx={res.path} --fp16 --saveEngine={res.path.with_suffix('.engine')}")
    return 0
