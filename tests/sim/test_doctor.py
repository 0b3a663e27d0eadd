"""Doctor checks of the simulated youBot: the ``sim`` plugins' ``doctor_checks`` hook."""

from __future__ import annotations

from youbotloc.config import Config, loads_config
from youbotloc.doctor import Check
from youbotloc.sim.doctor import MIN_FPS, sim_checks


def doctor_checks(cfg: Config) -> list[Check]:
    """What the hook gives for each simulated section, in the order ``youbotloc doctor``
    calls them."""
    return [c for kind in ("base", "arm", "camera") if getattr(cfg, kind).plugin == "sim"
            for c in sim_checks(kind, getattr(cfg, kind), cfg)]


def test_sim_checks_pass_on_the_default_set_up() -> None:
    checks = doctor_checks(loads_config("{}\n"))
    assert [c.name for c in checks] == ["sim world", "sim camera", "sim rendering rate"]
    by = {c.name: c for c in checks}
    assert by["sim world"].status == "ok"
    assert by["sim world"].detail.startswith("base, arm, camera simulated in virtual time")
    assert by["sim camera"].status == "ok"
    rate = by["sim rendering rate"]  # the rate depends on the machine, the verdict on the rate
    fps = float(rate.detail.split(" frames/s at 336x188 ")[0])
    assert rate.status == ("ok" if fps >= MIN_FPS else "warn"), rate
    assert (rate.fix == "") == (rate.status == "ok")


def test_the_world_is_reported_once_by_the_first_simulated_section() -> None:
    cfg = loads_config("base: {plugin: tmcl_serial}\nsim: {realtime: true}\n")
    checks = doctor_checks(cfg)
    assert [c.name for c in checks] == ["sim world", "sim camera", "sim rendering rate"]
    assert checks[0].detail.startswith("arm, camera simulated in real time")
    assert sim_checks("camera", cfg.camera, cfg)[0].name == "sim camera"
    both = loads_config("camera: {plugin: v4l2}\n")
    assert [c.name for c in doctor_checks(both)] == ["sim world"]


def test_a_camera_outside_the_room_is_reported() -> None:
    cfg = loads_config("camera_mount: {xyz: [0.0, 40.0, 0.0], rpy: [0.0, 0.0, 0.0]}\n")
    checks = {c.name: c for c in doctor_checks(cfg)}
    assert checks["sim camera"].status == "fail"
    assert "blank" in checks["sim camera"].detail
