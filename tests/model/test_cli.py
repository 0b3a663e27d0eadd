from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from youbotloc.cli import main


def test_import_of_the_cli_does_not_import_torch() -> None:
    code = ("import sys, youbotloc.cli as c; c.build_parser(); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "False"


def test_train_evaluate_export_commands(tiny_dataset: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "m.pt"
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("train:\n  architecture: cnn_bn\n  input_width: 48\n  input_height: 36\n"
                   "  batch_size: 16\n  epochs: 1\n")
    assert main(["-c", str(cfg), "train", str(tiny_dataset), "--out", str(model),
                 "--yaw-encoding", "cos_sin", "--arch-params", '{"pool": "global"}']) == 0
    assert "best epoch 1" in capsys.readouterr().out
    assert main(["-c", str(cfg), "train", str(tiny_dataset), "--out", str(model)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["-c", str(cfg), "train", str(tiny_dataset), "--out", str(model),
                 "--resume", "--epochs", "2"]) == 0
    assert "model:" in capsys.readouterr().out
    assert main(["evaluate", str(model), str(tiny_dataset), "--json", "--no-plots",
                 "--out", str(tmp_path / "ev")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["architecture"] == "cnn_bn" and rep["yaw_encoding"] == "cos_sin"
    assert main(["export", str(model), "--onnx"]) == 0
    assert model.with_suffix(".onnx").is_file()
    assert "max |torch - onnxruntime|" in capsys.readouterr().out


def test_user_errors_exit_2_with_one_line(tiny_dataset: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x80\x04 not a model")
    assert main(["evaluate", str(bad), str(tiny_dataset)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("youbotloc evaluate: error:") and "\n" not in err
    assert main(["export", str(bad), "--onnx", str(tmp_path / "x.onnx")]) == 2
    assert main(["train", str(tiny_dataset), "--out", str(tmp_path / "y.pt"),
                 "--epochs", "0"]) == 2
    assert "epochs" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "nowhere"), "--out", str(tmp_path / "z.pt")]) == 2
    assert main(["train", str(tiny_dataset), "--out", str(tmp_path / "z.pt"),
                 "--arch-params", "[1]"]) == 2
