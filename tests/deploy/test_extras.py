"""matplotlib, rosbags and mcap are the offline tools' extras: the Jetson runtime runs without."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OFFLINE = {"matplotlib": "plot", "rosbags": "bag", "mcap": "bag"}


def _names(reqs: list[str]) -> set[str]:
    return {re.split(r"[<>=;\[ ]", r, maxsplit=1)[0].lower() for r in reqs}


def _extras_installed(script: Path) -> set[str]:
    """Every extra name a script's ``extras=...`` assignments can install."""
    out: set[str] = set()
    for value in re.findall(r'^\s*extras="([^"]*)"', script.read_text(), re.M):
        value = value.replace("${extras:+$extras,}", "")  # appends to what was there
        assert "$" not in value, value
        out |= {e for e in value.split(",") if e}
    return out


def test_the_offline_packages_are_extras_not_dependencies() -> None:
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not _names(project["dependencies"]) & set(OFFLINE)
    extras = project["optional-dependencies"]
    for pkg, extra in OFFLINE.items():
        assert pkg in _names(extras[extra]), (pkg, extra)
        assert pkg in _names(extras["test"]), pkg  # the test suite exercises them


def test_install_sh_installs_them_and_the_jetson_install_does_not() -> None:
    assert {"plot", "bag"} <= _extras_installed(ROOT / "install.sh")
    jetson = _extras_installed(ROOT / "deploy" / "install.sh")
    assert jetson == {"onnx", "ethercat"}, jetson


BLOCK = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"matplotlib", "rosbags", "mcap"}:
            raise ImportError(f"No module named {name!r} (hidden by the test)")
        return None
sys.meta_path.insert(0, Block())
import youbotloc.infer.runtime, youbotloc.infer.sinks, youbotloc.infer.backends  # noqa
from youbotloc.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_the_runtime_and_doctor_run_without_them(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(f"runtime: {{model: {tmp_path / 'none.onnx'}}}\n"
                   f"recorder: {{out_dir: {tmp_path}, min_free_disk_mb: 0}}\n")
    r = subprocess.run([sys.executable, "-c", BLOCK, "-c", str(cfg), "doctor"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stdout.splitlines()
    assert r.returncode == 1 and lines[-1].endswith("check(s) failed"), r.stdout
    assert f"[FAIL] model {tmp_path / 'none.onnx'}: file not found" in lines
    # every check ran: none failed on an import (a service installed on this machine may
    # add failures of its own, which are not this test's business)
    assert not [ln for ln in lines if "the check itself failed" in ln
                or any(m in ln for m in ("matplotlib", "rosbags", "mcap"))], r.stdout
    assert "[ok  ] sink jsonl (sinks[0])" in lines and "[ok  ] arm motor errors: none" in lines
    r = subprocess.run([sys.executable, "-c", BLOCK, "run", "--help"], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0 and "usage: youbotloc run" in r.stdout, r.stderr
