"""The youbotloc command: --version, --help everywhere, one-line user errors with exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from youbotloc import __version__
from youbotloc.cli import COMMANDS, build_parser, main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"youbotloc {__version__}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    assert "usage: youbotloc" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage" in capsys.readouterr().err


def test_bad_config_is_one_line_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text("sim:\n  seed: seven\n")
    proc = subprocess.run([sys.executable, "-m", "youbotloc", "-c", str(bad), "doctor"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "robot.yaml:2: sim.seed: expected an integer" in lines[0]
    assert "Traceback" not in proc.stderr


def test_debug_shows_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text("sim:\n  seed: seven\n")
    proc = subprocess.run([sys.executable, "-m", "youbotloc", "--debug", "-c", str(bad),
                           "doctor"], capture_output=True, text=True)
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_parser_builds_without_heavy_imports() -> None:
    code = ("import sys; from youbotloc.cli import build_parser; build_parser(); "
            "print(','.join(m for m in ('torch', 'cv2', 'matplotlib', 'onnxruntime') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "", f"importing the CLI pulled in: {out}"
    assert build_parser().prog == "youbotloc"
