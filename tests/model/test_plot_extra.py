"""Training and evaluation without an extra. The plots are not their point: without matplotlib they
are skipped with one warning, said before any work, and the rest is written. Without torch a
torch model file is refused in one line."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest

from tests.conftest import tiny_config
from youbotloc.evaluate.model import evaluate
from youbotloc.model.train import train


@pytest.fixture
def no_matplotlib(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError


def _warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


def test_train_skips_the_curves_with_one_warning(tiny_dataset: Path, tmp_path: Path,
                                                 no_matplotlib: None,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    out = tmp_path / "m.pt"
    epochs: list[int] = []

    def on_epoch(row: dict[str, float]) -> None:
        if not epochs:  # the warning came before the first epoch
            assert any("loss curves" in w for w in _warnings(caplog))
        epochs.append(int(row["epoch"]))

    with caplog.at_level(logging.WARNING):
        train(tiny_dataset, out, tiny_config(epochs=1), progress=False, on_epoch=on_epoch)
    assert _warnings(caplog) == ["training's loss curves (curves.png) skipped: matplotlib is "
                                 "not installed (pip install 'youbotloc[plot]')"]
    assert out.is_file() and epochs == [1]
    assert not list(tmp_path.glob("*.png"))


def test_evaluate_skips_the_plots_with_one_warning(tiny_model: Path, tiny_dataset: Path,
                                                   tmp_path: Path, no_matplotlib: None,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    out = tmp_path / "report"
    with caplog.at_level(logging.WARNING):
        ev = evaluate(tiny_model, tiny_dataset, out_dir=out)
    assert _warnings(caplog) == ["evaluate's plots skipped: matplotlib is not installed "
                                 "(pip install 'youbotloc[plot]')"]
    assert (out / "report.json").is_file() and not list(out.glob("*.png")) and len(ev.rows) > 0
    caplog.clear()
    evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "r2", plots=False)
    assert _warnings(caplog) == []  # no plot asked for: nothing to warn about


def test_evaluate_without_torch_refuses_a_torch_model_in_one_line(
        tiny_model: Path, tiny_dataset: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.errors import PluginError

    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    with pytest.raises(PluginError, match=r"^evaluating a torch model file needs torch, "):
        evaluate(tiny_model, tiny_dataset, out_dir=tmp_path / "r")
    assert not (tmp_path / "r").exists()
