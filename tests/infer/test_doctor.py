"""``youbotloc doctor`` runtime checks: backend, sinks, installed service (systemctl faked)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pytest

from youbotloc.config import Config, default_config, loads_config
from youbotloc.doctor import Check
from youbotloc.infer import doctor

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def by_name(checks: Iterable[Check]) -> dict[str, Check]:
    return {c.name: c for c in checks}


def fake_systemctl(show: str) -> doctor.Runner:
    def run(cmd: Sequence[str]) -> subprocess.CompletedProcess[str]:
        assert cmd[:3] == ["systemctl", "show", "youbotloc.service"]
        return subprocess.CompletedProcess(cmd, 0, show, "")
    return run


def installed(tmp_path: Path, exe: str | None = None, ecat_dropin: bool = False) -> Path:
    d = tmp_path / "system"
    d.mkdir()
    text = (DEPLOY / "youbotloc.service").read_text()
    if exe:
        text = text.replace("/opt/youbotloc/venv/bin/youbotloc", exe)
    (d / "youbotloc.service").write_text(text)
    if ecat_dropin:
        (d / "youbotloc.service.d").mkdir()
        (d / "youbotloc.service.d" / "ethercat.conf").write_text("")
    return d


def test_not_installed_is_a_skip_with_the_install_hint(tmp_path: Path) -> None:
    c = doctor.service_checks(default_config(), unit_dirs=[tmp_path])
    assert [(x.status, x.fix) for x in c] == [("skip", doctor.INSTALL_HINT)]


def test_a_running_service_reports_its_status_line(tmp_path: Path) -> None:
    run = fake_systemctl("ActiveState=active\nSubState=running\nNRestarts=0\n"
                         "StatusText=29.8 fps, latency 9.1 ms (p95 11.0), 0 stale dropped\n")
    checks = by_name(doctor.service_checks(default_config(), run=run,
                                           unit_dirs=[installed(tmp_path, sys.executable)],
                                           systemd_running=True))
    assert checks["service executable"].status == "ok"
    st = checks["service state"]
    assert st.status == "ok" and "29.8 fps" in st.detail


def test_restarts_missing_venv_and_failed_state(tmp_path: Path) -> None:
    run = fake_systemctl("ActiveState=failed\nSubState=failed\nNRestarts=5\nResult=watchdog\n"
                         "UnitFileState=enabled\n")
    checks = by_name(doctor.service_checks(default_config(), run=run,
                                           unit_dirs=[installed(tmp_path)],
                                           systemd_running=True))
    assert checks["service executable"].status == "fail"
    st = checks["service state"]
    assert st.status == "fail" and "watchdog" in st.detail and "journalctl" in st.fix


def test_ethercat_without_the_dropin_fails(tmp_path: Path) -> None:
    cfg = loads_config("base: {plugin: ethercat}\n")
    names = by_name(doctor.service_checks(cfg, unit_dirs=[installed(tmp_path)],
                                          systemd_running=False))
    assert names["service CAP_NET_RAW"].status == "fail"
    assert names["service state"].status == "skip"


def test_sink_checks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)
    cfg = loads_config("sinks:\n  - {plugin: jsonl}\n  - {plugin: ros2}\n"
                       "  - {plugin: udp, params: {port: 99999}}\n  - {plugin: nope}\n")
    c = doctor.sink_checks(cfg)
    assert [x.status for x in c] == ["ok", "fail", "fail", "fail"]
    assert "ROS 2" in c[1].detail and "port" in c[2].detail and "nope" in c[3].detail
    assert doctor.sink_checks(loads_config("sinks: []\n"))[0].status == "warn"


def test_the_ros2_sink_hook_warns_when_tf_cannot_be_published(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from youbotloc.infer import sinks
    from youbotloc.infer.sinks import Ros2Sink
    if Ros2Sink.check_available() is not None:
        pytest.skip("rclpy is not importable here")
    cfg = loads_config("sinks:\n  - {plugin: ros2}\n  - {plugin: ros2, params: {tf: none}}\n")
    real = sinks.ros_unavailable
    monkeypatch.setattr(sinks, "ros_unavailable",
                        lambda *m: "tf2_ros: hidden" if "tf2_ros" in m else real(*m))
    (warn,) = Ros2Sink.doctor_checks("sinks[0]", cfg.sinks[0], cfg)
    assert (warn.name, warn.status) == ("sink ros2 (sinks[0]) TF", "warn")
    assert warn.detail.startswith("TF is off: tf2_ros is not importable")
    assert Ros2Sink.doctor_checks("sinks[1]", cfg.sinks[1], cfg) == []  # TF not asked for
    assert [c.status for c in doctor.sink_checks(cfg)] == ["ok", "ok"]  # available either way
    monkeypatch.setattr(sinks, "ros_unavailable", lambda *m: None)
    assert Ros2Sink.doctor_checks("sinks[0]", cfg.sinks[0], cfg) == []


def test_backend_checks_here() -> None:
    c = by_name(doctor.backend_checks(default_config()))
    assert c["runtime backend onnxruntime"].status == "ok"
    cuda = loads_config("runtime: {device: cuda, backend: onnxruntime}\n")
    assert by_name(doctor.backend_checks(cuda))["runtime backend onnxruntime"].status == "fail"


def _with_localizer(**lc: Any) -> Config:
    import dataclasses
    cfg = default_config()
    loc = dataclasses.replace(cfg.runtime.localizer, **lc)
    return dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, localizer=loc))


def test_localizer_check_off_map_missing_tampered_and_pinned(tmp_path: Path) -> None:
    import numpy as np

    from tests.localize import synth
    from youbotloc.model.io import file_sha256
    assert doctor.localizer_checks(default_config()) == []  # off: nothing to check
    (c,) = doctor.localizer_checks(_with_localizer(enabled=True, map=tmp_path / "none.npz"))
    assert c.status == "fail" and c.fix
    rng = np.random.default_rng(0)
    path = tmp_path / "m.npz"
    synth.write_map(path, [(synth.camera(0.0, 0.0, 0.0), synth.random_points(rng, 300, (0, 0)),
                            synth.descriptors(rng, 300), 0)], rows=[0, 1])
    (c,) = doctor.localizer_checks(_with_localizer(enabled=True, map=path,
                                                   map_sha256=file_sha256(path)))
    assert c.status == "ok" and "1 keyframes" in c.detail
    (c,) = doctor.localizer_checks(_with_localizer(enabled=True, map=path, map_sha256="0" * 64))
    assert c.status == "fail" and "map_sha256" in c.fix
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    (c,) = doctor.localizer_checks(_with_localizer(enabled=True, map=path))
    assert c.status == "fail"
