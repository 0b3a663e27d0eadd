"""The camera's doctor checks: the "cameras found" provider and the V4L2 plugin's own
``doctor_checks`` hook, run as ``youbotloc doctor`` runs them (provider, then the configured
plugin's hook), with the discovery roots pointed at a fake sysfs tree.
"""

from __future__ import annotations

from typing import cast

import pytest

from tests.drivers.camera.v4l2world import tree
from tests.fakes.cv2_capture import SAMPLE_CONF
from youbotloc import registry
from youbotloc.config import loads_config
from youbotloc.drivers.camera import discovery
from youbotloc.drivers.camera import doctor as camera_doctor
from youbotloc.drivers.camera.v4l2 import V4l2Camera
from youbotloc.interfaces import Device


def run_checks(cfg_text: str) -> list:
    """The provider's checks, then the configured camera plugin's own."""
    cfg = loads_config(cfg_text, "robot.yaml")
    cls = cast("type[Device]", registry.load("camera", cfg.camera.plugin))
    return camera_doctor.doctor_checks(cfg) + cls.doctor_checks("camera", cfg.camera, cfg)


@pytest.fixture
def roots(monkeypatch):
    def point(sys_root, dev_root) -> None:
        monkeypatch.setattr(discovery, "SYSFS_ROOT", sys_root)
        monkeypatch.setattr(discovery, "DEV_ROOT", dev_root)
    return point


@pytest.fixture
def _checks(roots):
    def checks(cfg_text, sys_root, dev_root):
        roots(sys_root, dev_root)
        out = run_checks(cfg_text)
        names = [c.name for c in out]
        assert len(names) == len(set(names)), names  # each check once, as before the split
        return {c.name: c for c in out}
    return checks


def test_doctor_lists_cameras_and_checks_the_v4l2_setup(tmp_path, _checks):
    sys_root, dev_root = tree(tmp_path)
    (tmp_path / "SN111.conf").write_text(SAMPLE_CONF)
    checks = _checks(f"camera:\n  plugin: v4l2\n  params:\n    calibration: {tmp_path}\n",
                     sys_root, dev_root)
    assert checks["cameras found"].status == "ok"
    assert "ZED 2" in checks["cameras found"].detail and "C920" in checks["cameras found"].detail
    assert checks["camera device"].status == "ok" and "video2" in checks["camera device"].detail
    assert checks["camera permissions"].status == "ok"
    assert checks["camera USB speed"].status == "ok"
    assert checks["camera calibration"].status == "ok"
    assert "baseline 119.9 mm" in checks["camera calibration"].detail


def test_doctor_fails_hd720_on_usb2_and_a_missing_calibration(tmp_path, _checks):
    sys_root, dev_root = tree(tmp_path)
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    serial: 222\n    mode: HD720\n"
                     f"    calibration: {tmp_path}\n", sys_root, dev_root)
    assert checks["camera USB speed"].status == "fail"
    assert "USB 3" in checks["camera USB speed"].fix
    assert checks["camera calibration"].status == "fail"
    assert "SN222.conf" in checks["camera calibration"].detail


def test_doctor_without_cameras_and_with_bad_params(tmp_path, _checks):
    empty = tmp_path / "empty"
    checks = _checks("camera:\n  plugin: v4l2\n", empty, empty)
    assert checks["cameras found"].status == "warn"
    assert checks["camera device"].status == "fail"
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    device: /nonexistent/video7\n",
                     empty, empty)
    assert checks["camera device"].status == "fail"
    checks = _checks("camera:\n  plugin: v4l2\n  params:\n    fps: -1\n", empty, empty)
    assert checks["camera v4l2 params"].status == "fail"
    assert "robot.yaml:4" in checks["camera v4l2 params"].detail
    checks = _checks("camera:\n  plugin: sim\n", empty, empty)
    assert checks["cameras found"].status == "skip"
    assert not [n for n in checks if n.startswith(("camera device", "camera v4l2", "replay"))]


def test_the_provider_knows_no_plugin_and_the_hook_takes_explicit_roots(tmp_path, roots):
    sys_root, dev_root = tree(tmp_path)
    roots(tmp_path / "elsewhere", tmp_path / "elsewhere")
    cfg = loads_config("camera:\n  plugin: v4l2\n", "robot.yaml")
    (found,) = camera_doctor.doctor_checks(cfg, sysfs_root=sys_root, dev_root=dev_root)
    assert found.name == "cameras found" and found.status == "ok"
    assert camera_doctor.doctor_checks(cfg) == []  # none here: the V4L2 plugin says so
    own = camera_doctor.v4l2_checks(V4l2Camera, "camera", cfg.camera, cfg,
                                    sysfs_root=sys_root, dev_root=dev_root)
    assert [c.name for c in own][:2] == ["camera device", "camera permissions"]
    assert "video2" in own[0].detail
    hooked = V4l2Camera.doctor_checks("camera", cfg.camera, cfg)
    assert [(c.name, c.status) for c in hooked][:2] == [("cameras found", "warn"),
                                                        ("camera device", "fail")]
    sim_names = [c.name for c in
                 registry.load("camera", "sim").doctor_checks("camera", cfg.camera, cfg)]
    assert sim_names and not [n for n in sim_names if n.startswith("camera device")]
