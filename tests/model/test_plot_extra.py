"""Training and evaluation without the ``plot`` extra: one clear error before any work."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.conftest import tiny_config
from youbotloc.errors import PluginError
from youbotloc.evaluate.model import evaluate
from youbotloc.model.train import train


@pytest.fixture
def no_matplotlib(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError


def test_train_names_the_extra_before_training(tiny_dataset: Path, tmp_path: Path,
                                               no_matplotlib: None) -> None:
    out = tmp_path / "m.pt"
    with pytest.raises(PluginError, match=r"loss curves.*pip install 'youbotloc\[plot\]'"):
        train(tiny_dataset, out, tiny_config(epochs=1), progress=False)
    assert list(tmp_path.iterdir()) == []  # nothing trained, nothing written


def test_evaluate_names_the_extra_and_leaves_no_folder(tiny_model: Path, tiny_dataset: Path,
                                                       tmp_path: Path,
                                                       no_matplotlib: None) -> None:
    out = tmp_path / "report"
    with pytest.raises(PluginError, match=r"--no-plots.*pip install 'youbotloc\[plot\]'"):
        evaluate(tiny_model, tiny_dataset, out_dir=out)
    assert not out.exists()
    ev = evaluate(tiny_model, tiny_dataset, out_dir=out, plots=False)  # the way round it
    assert (out / "report.json").is_file() and not list(out.glob("*.png")) and len(ev.rows) > 0
