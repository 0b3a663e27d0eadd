"""Regenerate ``old_models/``: small model files written by youbotloc 0.1.0 at main 8c25c03 (the
architectures as a dict of builders), and each one's outputs on a fixed input (``outputs.npz``;
the input is ``pixels / 64 - 2``). The tests load them with today's code and expect the same
outputs: these files are the old format on purpose, so run this only to add a case, with the
old code checked out.

    python tests/model/data/make_old_models.py
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from youbotloc.model.io import ModelMeta, save_model
from youbotloc.model.nets import build, resolve_params

OUT = Path(__file__).with_name("old_models")
SIZE = (40, 32)
CASES = {
    "thesis": ("thesis", {"filters": 4, "dense": [16, 8]}, "degrees"),
    "cnn_bn": ("cnn_bn", {"channels": [4, 8], "grid": [2, 3], "hidden": 16}, "cos_sin"),
    "cnn_bn_global": ("cnn_bn", {"channels": [4, 6, 8], "pool": "global", "hidden": 8,
                                 "label_norm": False}, "degrees"),
    "hybrid": ("hybrid", {"base": "thesis", "base_params": {"filters": 4, "dense": [16, 8]},
                          "k": 2, "blend": 0.25, "retrieval": "thumbnails", "mode": "rerank"},
               "cos_sin"),
}


def main() -> None:
    OUT.mkdir(exist_ok=True)
    g = torch.Generator().manual_seed(7)
    pixels = np.random.default_rng(7).integers(0, 256, (5, 3, SIZE[1], SIZE[0]), np.uint8)
    x = torch.from_numpy(pixels.astype(np.float32) / 64.0 - 2.0)
    expected: dict[str, Any] = {"pixels": pixels}
    for case, (arch, params, yaw) in CASES.items():
        torch.manual_seed(3)
        outputs = 4 if yaw == "cos_sin" else 3
        p = resolve_params(arch, params)
        net: Any = build(arch, {**p, "outputs": outputs}, SIZE)
        net.set_label_stats(torch.arange(outputs) * 10.0, torch.full((outputs,), 2.0))
        if arch == "hybrid":
            with torch.no_grad():
                bank_x = torch.randn(6, 3, SIZE[1], SIZE[0], generator=g)
                poses = torch.randn(6, outputs, generator=g) * 50
                net.set_bank(net.key(bank_x), poses)
            p = {**p, **net.arch_params_update()}
        net.eval()
        for m in net.modules():  # batch-norm statistics that are not the defaults
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                assert m.running_mean is not None and m.running_var is not None
                m.running_mean.uniform_(-0.5, 0.5, generator=g)
                m.running_var.uniform_(0.5, 1.5, generator=g)
        meta = ModelMeta(architecture=arch, input_width=SIZE[0], input_height=SIZE[1],
                         arch_params=p, yaw_encoding=yaw)  # type: ignore[arg-type]
        save_model(OUT / f"{case}.pt", net, meta)
        with torch.no_grad():
            expected[case] = net(x).numpy()
    np.savez_compressed(OUT / "outputs.npz", **expected)


if __name__ == "__main__":
    main()
