"""deploy/install.sh and uninstall.sh, staged into a temporary root (no root rights needed)."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def sh(*args: str, ok: bool = True) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(["bash", *args], capture_output=True, text=True, timeout=60)
    if ok:
        assert r.returncode == 0, r.stdout + r.stderr
    return r


def tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def model(tmp_path: Path) -> Path:
    p = tmp_path / "lab.onnx"
    p.write_bytes(b"fake onnx bytes")
    return p


def test_scripts_parse() -> None:
    for s in ("install.sh", "uninstall.sh"):
        sh("-n", str(DEPLOY / s))
    if shutil.which("shellcheck"):
        r = subprocess.run(["shellcheck", "-S", "warning", str(DEPLOY / "install.sh"),
                            str(DEPLOY / "uninstall.sh")], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout


def test_install_is_idempotent_and_keeps_the_users_config(tmp_path: Path, model: Path) -> None:
    root = tmp_path / "root"
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--model", str(model))
    first = tree(root)
    assert "etc/systemd/system/youbotloc.service" in first
    assert "etc/udev/rules.d/99-youbotloc.rules" in first
    assert "var/lib/youbotloc/models/model.onnx" in first
    cfg = root / "etc/youbotloc/robot.yaml"
    # an .onnx model: the freshly installed config points at it
    assert "model: /var/lib/youbotloc/models/model.onnx" in cfg.read_text()
    r = sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--model", str(model))
    assert tree(root) == first
    assert "installed" not in r.stdout  # nothing rewritten the second time
    cfg.write_text(cfg.read_text() + "# my edit\n")
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv",
       "--config", str(DEPLOY / "robot.yaml"))
    assert cfg.read_text().endswith("# my edit\n")
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--force-config")
    assert not cfg.read_text().endswith("# my edit\n")
    assert (cfg.parent / "robot.yaml.bak").read_text().endswith("# my edit\n")


def test_ethercat_config_gets_the_cap_net_raw_dropin(tmp_path: Path) -> None:
    root = tmp_path / "root"
    cfg = tmp_path / "ecat.yaml"
    cfg.write_text((DEPLOY / "robot.yaml").read_text().replace(
        "base:\n  plugin: shim", "base:\n  plugin: ethercat", 1))
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--config", str(cfg))
    dropin = root / "etc/systemd/system/youbotloc.service.d/ethercat.conf"
    assert dropin.read_text() == (DEPLOY / "ethercat.conf").read_text()
    # back to a config without EtherCAT: the capability goes away again
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--force-config")
    assert not dropin.exists()


def test_custom_prefix_rewrites_exec_start(tmp_path: Path) -> None:
    root = tmp_path / "root"
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--prefix", "/srv/ybl")
    unit = (root / "etc/systemd/system/youbotloc.service").read_text()
    assert "ExecStart=/srv/ybl/venv/bin/youbotloc " in unit and "/opt/youbotloc" not in unit


def test_bad_arguments(tmp_path: Path) -> None:
    r = sh(str(DEPLOY / "install.sh"), "--root", str(tmp_path), "--model", "/nope.pt", ok=False)
    assert r.returncode == 2 and "not found" in r.stderr
    r = sh(str(DEPLOY / "install.sh"), "--bogus", ok=False)
    assert r.returncode == 2 and "unknown option" in r.stderr


def test_uninstall_keeps_data_unless_purged(tmp_path: Path, model: Path) -> None:
    root = tmp_path / "root"
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--model", str(model))
    sh(str(DEPLOY / "uninstall.sh"), "--root", str(root))
    left = tree(root)
    assert not any(k.startswith(("etc/systemd", "etc/udev")) for k in left)
    assert "etc/youbotloc/robot.yaml" in left and "var/lib/youbotloc/models/model.onnx" in left
    sh(str(DEPLOY / "uninstall.sh"), "--root", str(root))  # again: nothing to do, no error
    sh(str(DEPLOY / "uninstall.sh"), "--root", str(root), "--purge")
    assert tree(root) == {}


def test_ros_environment_is_captured_once(tmp_path: Path) -> None:
    root = tmp_path / "root"
    ros = root / "opt/ros/humble"
    ros.mkdir(parents=True)
    (ros / "setup.bash").write_text(
        "export AMENT_PREFIX_PATH=/opt/ros/humble\n"
        "export PYTHONPATH=/opt/ros/humble/lib/python3.10/site-packages\n"
        "export ROS_DISTRO=humble\nexport UNRELATED=1\n")
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv")
    env = (root / "etc/youbotloc/environment").read_text().splitlines()
    assert "ROS_DISTRO=humble" in env and "AMENT_PREFIX_PATH=/opt/ros/humble" in env
    assert not any(x.startswith("UNRELATED=") for x in env)
    (root / "etc/youbotloc/environment").write_text("ROS_DOMAIN_ID=7\n")
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv")
    assert (root / "etc/youbotloc/environment").read_text() == "ROS_DOMAIN_ID=7\n"


def _runtime_model(cfg: Path) -> str:
    import yaml
    return str(yaml.safe_load(cfg.read_text())["runtime"]["model"])


def test_the_config_points_at_the_model_installed_last(tmp_path: Path) -> None:
    """--model m.pt after --model m.onnx used to keep robot.yaml on the old .onnx."""
    root = tmp_path / "root"
    cfg = root / "etc/youbotloc/robot.yaml"
    models = root / "var/lib/youbotloc/models"
    for name, blob in (("m.onnx", b"onnx"), ("m.pt", b"torch"), ("m.onnx", b"onnx")):
        (tmp_path / name).write_bytes(blob)
        r = sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv",
               "--model", str(tmp_path / name))
        ext = name.split(".")[1]
        assert _runtime_model(cfg) == f"/var/lib/youbotloc/models/model.{ext}"
        assert (models / f"model.{ext}").read_bytes() == blob
        assert f"runtime.model /var/lib/youbotloc/models/model.{'pt' if ext == 'onnx' else 'onnx'}"\
               f" -> /var/lib/youbotloc/models/model.{ext}" in r.stdout
    # comments and the rest of the file are kept
    assert cfg.read_text().replace("model.onnx", "model.pt") == (DEPLOY / "robot.yaml").read_text()


@pytest.mark.parametrize("text", [
    "name: a\nruntime:\n  backend: auto\n  model: /home/me/old.onnx   # mine\nsinks: []\n",
    "name: a\nruntime:\n  backend: auto\n\nsinks: []\n",
    "name: a\nsinks: []\n",
    "name: a\nruntime:\n  fusion:\n    model: not-this-one\n  model: '/x y/old.pt'\n",
])
def test_any_block_config_gets_the_installed_model(tmp_path: Path, model: Path,
                                                   text: str) -> None:
    import yaml
    root = tmp_path / "root"
    user = tmp_path / "user.yaml"
    user.write_text(text)
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--config", str(user),
       "--model", str(model))
    cfg = root / "etc/youbotloc/robot.yaml"
    assert _runtime_model(cfg) == "/var/lib/youbotloc/models/model.onnx"
    got, want = yaml.safe_load(cfg.read_text()), yaml.safe_load(text)
    want.setdefault("runtime", {})["model"] = "/var/lib/youbotloc/models/model.onnx"
    assert got == want
    assert ("# mine" in cfg.read_text()) == ("# mine" in text)


def test_a_flow_style_runtime_section_is_an_error_not_a_guess(tmp_path: Path,
                                                              model: Path) -> None:
    user = tmp_path / "user.yaml"
    user.write_text("runtime: {model: /old.pt}\n")
    r = sh(str(DEPLOY / "install.sh"), "--root", str(tmp_path / "root"), "--no-venv",
           "--config", str(user), "--model", str(model), ok=False)
    assert r.returncode == 2 and "runtime.model: /var/lib/youbotloc/models/model.onnx" in r.stderr


def test_the_shim_install_makes_the_key_and_the_jetson_install_asks_for_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import stat
    import sys
    monkeypatch.setenv("PYTHON", sys.executable)
    pc = tmp_path / "pc"
    r = sh(str(DEPLOY / "install.sh"), "--root", str(pc), "--no-venv", "--shim")
    key = pc / "etc/youbotloc/shim.key"
    assert key.is_file() and stat.S_IMODE(key.stat().st_mode) == 0o600
    assert "copy it to the Jetson" in r.stdout
    first = key.read_bytes()
    sh(str(DEPLOY / "install.sh"), "--root", str(pc), "--no-venv", "--shim")
    assert key.read_bytes() == first  # an existing key is never replaced
    jetson = tmp_path / "jetson"
    r = sh(str(DEPLOY / "install.sh"), "--root", str(jetson), "--no-venv")
    assert not (jetson / "etc/youbotloc/shim.key").exists()
    assert "copy it from the youBot PC" in r.stderr


def test_a_map_is_installed_and_pinned_in_the_config(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from youbotloc.config import load_config
    monkeypatch.setenv("PYTHON", sys.executable)
    root = tmp_path / "root"
    m = tmp_path / "lab.npz"
    m.write_bytes(b"not really a map, but bytes with a hash")
    sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--map", str(m))
    dst = root / "var/lib/youbotloc/models/map.npz"
    assert dst.read_bytes() == m.read_bytes()
    text = (root / "etc/youbotloc/robot.yaml").read_text()
    assert "# " in text  # the shipped file's comments survive
    cfg = load_config(root / "etc/youbotloc/robot.yaml")
    lc = cfg.runtime.localizer
    assert lc.enabled and str(lc.map) == "/var/lib/youbotloc/models/map.npz"
    assert lc.map_sha256 == hashlib.sha256(m.read_bytes()).hexdigest()
    r = sh(str(DEPLOY / "install.sh"), "--root", str(root), "--no-venv", "--map", "/nope.npz",
           ok=False)
    assert r.returncode == 2 and "not found" in r.stderr
