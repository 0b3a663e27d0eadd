"""Model files written before the architectures became registry plugins load with today's code
and give the outputs they gave then (``data/old_models``, made by ``data/make_old_models.py`` at
main 8c25c03)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from youbotloc.model.io import load_model

DATA = Path(__file__).with_name("data") / "old_models"
CASES = ("thesis", "cnn_bn", "cnn_bn_global", "hybrid")


@pytest.mark.parametrize("case", CASES)
def test_an_old_model_file_gives_the_outputs_it_gave(case: str) -> None:
    ref = np.load(DATA / "outputs.npz")
    x = torch.from_numpy(ref["pixels"].astype(np.float32) / 64.0 - 2.0)
    loaded = load_model(DATA / f"{case}.pt")
    with torch.no_grad():
        out = loaded.module(x).numpy()
    np.testing.assert_allclose(out, ref[case], rtol=1e-5, atol=1e-4)


def test_the_old_hybrid_keeps_its_bank_and_settings() -> None:
    loaded = load_model(DATA / "hybrid.pt")
    m = loaded.module
    assert loaded.meta.architecture == "hybrid"
    assert (m.bank_size, m.k, m.mode, m.retrieval, m.blend) == (6, 2, "rerank", "thumbnails",
                                                                0.25)
