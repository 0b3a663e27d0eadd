"""Doctor checks of the simulated youBot."""

from __future__ import annotations

from youbotloc.config import loads_config
from youbotloc.sim.doctor import doctor_checks


def test_sim_checks_pass_on_the_default_set_up() -> None:
    checks = {c.name: c for c in doctor_checks(loads_config("{}\n"))}
    assert checks["sim world"].status == "ok"
    assert "virtual time" in checks["sim world"].detail
    assert checks["sim camera"].status == "ok"
    assert checks["sim rendering rate"].status in ("ok", "warn")  # depends on the machine
    assert "frames/s at 336x188" in checks["sim rendering rate"].detail


def test_a_camera_outside_the_room_is_reported() -> None:
    cfg = loads_config("camera_mount: {xyz: [0.0, 40.0, 0.0], rpy: [0.0, 0.0, 0.0]}\n")
    checks = {c.name: c for c in doctor_checks(cfg)}
    assert checks["sim camera"].status == "fail"
    assert "blank" in checks["sim camera"].detail


def test_no_sim_devices_no_checks() -> None:
    cfg = loads_config("base: {plugin: tmcl_serial}\narm: {plugin: tmcl_serial}\n"
                       "camera: {plugin: v4l2}\n")
    assert doctor_checks(cfg) == []
