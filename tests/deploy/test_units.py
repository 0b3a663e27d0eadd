"""The systemd units, udev rules and example config in deploy/: systemd-analyze verify, the
security exposure score as a threshold, and the settings the runtime relies on."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from youbotloc import registry
from youbotloc.config import KeyPath, PluginSpec, load_config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNITS = ["youbotloc.service", "youbotloc-record@.service", "youbotloc-shim.service"]
#: highest exposure score allowed per unit (the shim needs CAP_NET_RAW and packet sockets for
#: EtherCAT and cannot use PrivateUsers)
MAX_EXPOSURE = {"youbotloc.service": 2.0, "youbotloc-record@.service": 2.0,
                "youbotloc-shim.service": 2.2}


def need_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if os.environ.get("YOUBOTLOC_REQUIRE_TOOLS") == "1":
            pytest.fail(f"{name} is required (YOUBOTLOC_REQUIRE_TOOLS=1) but not installed")
        pytest.skip(f"{name} not installed")
    return path


def unit_settings(name: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in (DEPLOY / name).read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", "[")):
            continue
        k, _, v = line.partition("=")
        out.setdefault(k, []).append(v)
    return out


@pytest.fixture(scope="module")
def runnable_units(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The units with ExecStart pointing at this checkout's youbotloc (verify checks it)."""
    d = tmp_path_factory.mktemp("units")
    exe = shutil.which("youbotloc") or str(Path(sys.executable).with_name("youbotloc"))
    for u in UNITS:
        text = (DEPLOY / u).read_text().replace("/opt/youbotloc/venv/bin/youbotloc", exe)
        (d / u).write_text(text)
    return d


def test_units_verify(runnable_units: Path) -> None:
    tool = need_tool("systemd-analyze")
    files = [str(runnable_units / u) for u in UNITS]
    r = subprocess.run([tool, "verify", "--man=no", *files], capture_output=True, text=True,
                       timeout=60)
    ours = [line for line in (r.stdout + r.stderr).splitlines()
            if any(u.replace("@.", "@") in line or u in line for u in UNITS)
            or "youbotloc" in line]
    assert r.returncode == 0 and ours == [], r.stdout + r.stderr


@pytest.mark.parametrize("unit", UNITS)
def test_security_exposure(unit: str) -> None:
    tool = need_tool("systemd-analyze")
    r = subprocess.run([tool, "security", "--offline=true", "--no-pager", str(DEPLOY / unit)],
                       capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= MAX_EXPOSURE[unit], r.stdout


def test_the_runtime_unit_settings() -> None:
    s = unit_settings("youbotloc.service")
    one = {k: v[-1] for k, v in s.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    assert one["Restart"] == "on-failure"
    assert one["User"] == "youbotloc" and one["Group"] == "youbotloc"
    assert "/etc/youbotloc/robot.yaml run" in one["ExecStart"]
    assert int(one["WatchdogSec"].rstrip("s")) >= 4
    # a clean stop (sinks flushed, camera closed) fits well inside the stop timeout
    assert 5 <= int(one["TimeoutStopSec"].rstrip("s")) <= 30
    assert one["KillSignal"] == "SIGTERM"
    assert one["StandardOutput"] == "journal" and one["StandardError"] == "journal"
    for k, v in {"NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes",
                 "PrivateTmp": "yes", "DevicePolicy": "closed", "CapabilityBoundingSet": ""
                 }.items():
        assert one[k] == v, k
    allowed = " ".join(s["DeviceAllow"])
    for dev in ("char-video4linux", "char-ttyUSB", "char-ttyACM"):
        assert dev in allowed
    assert "AF_CAN" in one["RestrictAddressFamilies"]
    assert "AF_PACKET" not in one["RestrictAddressFamilies"]  # only with the EtherCAT drop-in


def test_ethercat_dropin_adds_only_cap_net_raw() -> None:
    text = (DEPLOY / "ethercat.conf").read_text()
    caps = re.findall(r"^(?:CapabilityBoundingSet|AmbientCapabilities)=(.*)$", text, re.M)
    assert caps == ["CAP_NET_RAW", "CAP_NET_RAW"]
    assert "AF_PACKET" in text


def test_shim_and_recorder_units() -> None:
    shim = {k: v[-1] for k, v in unit_settings("youbotloc-shim.service").items()}
    assert shim["CapabilityBoundingSet"] == "CAP_NET_RAW" and " shim " in shim["ExecStart"] + " "
    # its example passes --allow-commands, which the shim obeys only with a key: the key too
    text = (DEPLOY / "youbotloc-shim.service").read_text()
    example = next(ln for ln in text.splitlines() if "YOUBOTLOC_SHIM_ARGS=" in ln)
    assert "--allow-commands" in example and "--key /etc/youbotloc/shim.key" in example
    assert "youbotloc shim keygen --out /etc/youbotloc/shim.key" in text
    cfg = load_config(DEPLOY / "robot.yaml")
    assert cfg.shim.key == cfg.base.params["key"] == cfg.arm.params["key"] \
        == "/etc/youbotloc/shim.key"
    rec = {k: v[-1] for k, v in unit_settings("youbotloc-record@.service").items()}
    assert rec["Type"] == "exec" and rec["Restart"] == "no"
    assert "--out /var/lib/youbotloc/sessions/%i" in rec["ExecStart"]
    assert rec["Conflicts"] == "youbotloc.service"


def test_example_config_loads_with_every_plugin_param_checked() -> None:
    cfg = load_config(DEPLOY / "robot.yaml")
    assert cfg.camera.plugin == "v4l2" and cfg.runtime.pose_guard.mode == "refuse"
    sections: list[tuple[str, PluginSpec, KeyPath]] = [
        ("base", cfg.base, ("base",)), ("arm", cfg.arm, ("arm",)),
        ("camera", cfg.camera, ("camera",))]
    sections += [("sink", s, ("sinks", i)) for i, s in enumerate(cfg.sinks)]
    for kind, spec, path in sections:
        cls = registry.load(kind, spec.plugin)
        registry.plugin_config(cls, spec.params, cfg.source, path + ("params",))


def test_udev_rules_are_well_formed() -> None:
    ops = re.compile(r'^[A-Z_]+(\{[^}]+\})?(==|!=|=|\+=|:=)"[^"]*"$')
    lines = [ln for ln in (DEPLOY / "99-youbotloc.rules").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert len(lines) >= 4
    for ln in lines:
        for part in ln.split(", "):
            assert ops.match(part.strip()), part
    text = "\n".join(lines)
    assert 'ATTRS{idVendor}=="2b03"' in text and "f780" in text  # ZED 2
    assert 'SYMLINK+="zed"' in text
