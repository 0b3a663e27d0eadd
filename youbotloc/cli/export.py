"""``youbotloc export MODEL --onnx [OUT]``: ONNX for the Jetson, checked against torch;
``youbotloc export MODEL --int8 --calibrate DATASET [--onnx OUT]``: int8 ONNX for the CPU,
calibrated on the dataset's train rows and refused unless it keeps accuracy on its held-out
rows."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from youbotloc.cli.common import config_from_args
from youbotloc.config.export import ExportConfig
from youbotloc.config.flags import add_section_flags
from youbotloc.errors import UsageError

#: the ``export:`` settings of the int8 quantization (the rest apply to every export)
_INT8_FIELDS = ("calibration_rows", "calibration_method", "quant_format", "per_channel",
                "reduce_range", "quantize_ops", "split", "held_out_rows",
                "max_position_loss_m", "max_yaw_loss_deg")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="export a model to ONNX (for onnxruntime / TensorRT on the Jetson), "
                       "or to int8 ONNX for the CPU",
        description="Write MODEL as ONNX with its metadata in metadata_props['youbotloc_meta'] "
                    "and check onnxruntime's outputs against torch. With --int8 --calibrate "
                    "DATASET: onnxruntime static int8 quantization calibrated on DATASET's "
                    "train rows, refused (nothing written) when its errors on the held-out "
                    "rows are worse than fp32's by more than export.max_position_loss_m / "
                    "export.max_yaw_loss_deg.")
    p.add_argument("model", help="model file (.pt)")
    p.add_argument("--onnx", nargs="?", const="", metavar="OUT",
                   help="write ONNX (default name: MODEL with .onnx, with --int8 "
                        "MODEL.int8.onnx)")
    p.add_argument("--int8", action="store_true",
                   help="write an int8 model (needs --calibrate DATASET)")
    p.add_argument("--calibrate", metavar="DATASET",
                   help="with --int8: the dataset whose train rows calibrate and whose "
                        "held-out rows (select, else test) check the int8 model")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    add_section_flags(p, ExportConfig, ("export",), skip=_INT8_FIELDS, check_at_parse=True)
    add_section_flags(p, ExportConfig, ("export",), only=_INT8_FIELDS, check_at_parse=True,
                      title="int8 settings, with --int8 (export:; flags override the config "
                            "file)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args).export
    if args.int8:
        return _run_int8(args, cfg)
    if args.calibrate:
        raise UsageError("--calibrate is for --int8")
    if args.onnx is None:
        raise UsageError("name what to write: --onnx [OUT], or --int8 --calibrate DATASET")
    from youbotloc.model.export import export_onnx
    out = Path(args.onnx) if args.onnx else Path(args.model).with_suffix(".onnx")
    res = export_onnx(args.model, out, opset=cfg.opset, check=cfg.check,
                      atol=cfg.atol, overwrite=args.overwrite)
    diff = "not checked" if res.max_abs_diff is None else f"max |torch - onnxruntime| " \
                                                          f"{res.max_abs_diff:.2e}"
    print(f"wrote {res.path} (opset {res.opset}, {diff})")
    print("TensorRT on the Jetson: onnxruntime with TensorrtExecutionProvider, or "
          f"trtexec --onnx={res.path} --fp16 --saveEngine={res.path.with_suffix('.engine')}")
    return 0


def _run_int8(args: argparse.Namespace, cfg: ExportConfig) -> int:
    if not args.calibrate:
        raise UsageError("--int8 needs --calibrate DATASET (the rows that calibrate it)")
    from youbotloc.model.quantize import default_path, quantize_onnx
    out = Path(args.onnx) if args.onnx else default_path(args.model)
    res = quantize_onnx(args.model, args.calibrate, out, cfg, overwrite=args.overwrite)
    r = res.rows
    print(f"held-out {r.held_out_role} rows of the {r.split} split ({len(r.held_out)}), "
          f"mean errors: fp32 {res.fp32.position_m:.4f} m {math.degrees(res.fp32.yaw_rad):.3f} "
          f"deg, int8 {res.int8.position_m:.4f} m {math.degrees(res.int8.yaw_rad):.3f} deg, "
          f"difference {res.int8.position_m - res.fp32.position_m:+.4f} m "
          f"{math.degrees(res.int8.yaw_rad - res.fp32.yaw_rad):+.3f} deg (bounds "
          f"{cfg.max_position_loss_m:g} m, {cfg.max_yaw_loss_deg:g} deg)")
    print(f"wrote {res.path} (int8 {cfg.quant_format}, calibrated on {len(r.calibration)} "
          f"train rows, {cfg.calibration_method}); run it with: youbotloc run --model "
          f"{res.path}")
    return 0
