"""The ``export:`` section: how ``youbotloc export`` writes ONNX, and the int8 quantization."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from youbotloc.config.parse import check_fields

#: the operators quantized by default: the convolutions and dense layers that hold the work,
#: and the ones between them that are exact on integers (so no dequantize/quantize pair sits
#: between two integer kernels). The label scaling after the last layer (Mul, Add) and a
#: hybrid's retrieval (MatMul, Softmax, TopK) stay float.
QUANTIZE_OPS = ("Conv", "Gemm", "Relu", "Clip", "MaxPool", "AveragePool", "GlobalAveragePool",
                "Flatten", "Reshape")


@dataclass(frozen=True)
class ExportConfig:
    """How ``youbotloc export`` writes a model as ONNX (``export:``), and how ``--int8``
    quantizes it (onnxruntime static quantization, calibrated on the dataset's train rows and
    gated on its held-out rows: docs/runtime.md).

    Attributes:
        opset: the ONNX opset.
        atol: largest allowed |torch - onnxruntime| of the fp32 export (cm / deg).
        check: compare onnxruntime's outputs with torch's on the fp32 export.
        calibration_rows: with --int8, train rows (evenly spaced over the split's train
            role) run through the model's own preprocessing to calibrate the activations.
        calibration_method: how the activation ranges are chosen from them: minmax,
            entropy or percentile (onnxruntime's calibrators; the last two hold histograms).
        quant_format: qdq (QuantizeLinear/DequantizeLinear pairs, fused to integer kernels
            by onnxruntime; the format TensorRT reads too) or qoperator (QLinearConv nodes).
        per_channel: one weight scale per output channel (else one per tensor).
        reduce_range: 7-bit weights: on a CPU without VNNI (AVX2) the u8 x s8 kernels
            saturate with 8-bit weights.
        quantize_ops: the ONNX operators quantized; the others stay float (by default the
            label scaling after the last layer and a hybrid's retrieval, a MatMul against its
            bank of keys).
        split: the dataset's split whose train rows calibrate and whose held-out rows
            (select, else test) gate: auto (the model's own training split, else time_block),
            time_block or random.
        held_out_rows: the most held-out rows to score fp32 and int8 on (evenly spaced;
            0: all of them).
        max_position_loss_m: refuse the int8 model when its mean position error on the
            held-out rows exceeds the fp32 model's by more than this (m).
        max_yaw_loss_deg: likewise for the mean yaw error (degrees).
    """

    opset: int = field(default=17, metadata={"min": 7, "max": 30})
    atol: float = field(default=1e-2, metadata={"gt": 0.0, "max": 1e6})
    check: bool = True
    calibration_rows: int = field(default=64, metadata={"min": 1, "max": 100_000})
    calibration_method: Literal["minmax", "entropy", "percentile"] = "minmax"
    quant_format: Literal["qdq", "qoperator"] = "qdq"
    per_channel: bool = True
    reduce_range: bool = True
    quantize_ops: tuple[str, ...] = field(default=QUANTIZE_OPS, metadata={"min_len": 1})
    split: Literal["auto", "time_block", "random"] = "auto"
    held_out_rows: int = field(default=0, metadata={"min": 0, "max": 10_000_000})
    max_position_loss_m: float = field(default=0.02, metadata={"min": 0.0, "max": 1000.0})
    max_yaw_loss_deg: float = field(default=1.0, metadata={"min": 0.0, "max": 180.0})

    def __post_init__(self) -> None:
        check_fields(self)
        bad = [op for op in self.quantize_ops if not (op.isidentifier() and op[:1].isupper())]
        if bad:
            raise ValueError(f"quantize_ops: ONNX operator names (Conv, Gemm, MatMul...), "
                             f"got {bad!r}")
