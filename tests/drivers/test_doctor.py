"""Doctor checks of the base/arm links.

The TMCL and EtherCAT checks are called as ``drivers.doctor.<fn>(kind, spec, cfg)``, the way
their plugin classes' ``doctor_checks`` hooks call them; the shim's and ROS 2's go through
``youbotloc doctor``'s hook runner (:func:`youbotloc.cli.doctor.device_checks`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest

from tests.fakes.tmcl_module import PtyTmclServer, youbot_base_modules
from youbotloc.cli.doctor import device_checks
from youbotloc.clock import REMOTE, MonotonicClock
from youbotloc.config import Config, PluginSpec, loads_config
from youbotloc.doctor import Check
from youbotloc.drivers import doctor, ethercat, ros2
from youbotloc.drivers.shim import ShimServer
from youbotloc.drivers.shim import client as shim_client
from youbotloc.interfaces import BaseDriver
from youbotloc.types import BaseSample, Odometry, WheelState


def _cfg(text: str) -> Config:
    return loads_config(text, "robot.yaml")


def _base(text: str) -> tuple[PluginSpec, Config]:
    cfg = _cfg(text)
    return cfg.base, cfg


def _links(fn: Callable[[str, PluginSpec, Config], list[Check]], text: str) -> list[Check]:
    """``fn``'s checks for the base, then the arm, of the config ``text``."""
    cfg = _cfg(text)
    return fn("base", cfg.base, cfg) + fn("arm", cfg.arm, cfg)


def test_missing_serial_port() -> None:
    checks = doctor.serial_link_checks("base", *_base("base:\n  plugin: tmcl_serial\n"
                                                       "  params:\n    transport: {port: "
                                                       "/dev/ttyNOPE9}\n"))
    assert [(c.name, c.status, c.detail) for c in checks] == [
        ("base serial port /dev/ttyNOPE9", "fail", "does not exist")]
    assert "/dev/serial/by-id" in checks[0].fix


def test_the_arm_on_the_base_link_is_checked_once() -> None:
    port = "    transport: {port: /dev/ttyNOPE9}\n"
    same = _links(doctor.serial_link_checks,
                  f"base:\n  plugin: tmcl_serial\n  params:\n{port}"
                  f"arm:\n  plugin: tmcl_serial\n  params:\n{port}")
    assert [c.name for c in same] == ["base serial port /dev/ttyNOPE9"]
    apart = _links(doctor.serial_link_checks,
                   f"base:\n  plugin: tmcl_serial\n  params:\n{port}"
                   "arm:\n  plugin: tmcl_serial\n  params:\n"
                   "    transport: {port: /dev/ttyNOPE8}\n")
    assert [c.name for c in apart] == ["base serial port /dev/ttyNOPE9",
                                       "arm serial port /dev/ttyNOPE8"]


def test_serial_port_answers_and_silent_module() -> None:
    bus = youbot_base_modules()
    with PtyTmclServer(bus) as srv:
        cfg = _cfg(f"base:\n  plugin: tmcl_serial\n  params:\n"
                   f"    transport: {{port: {srv.port}}}\n")
        checks = doctor.serial_link_checks("base", cfg.base, cfg)
        assert [(c.status, c.detail) for c in checks] == [("ok", ""), ("ok", "module 1 answers")]
        bus[1].faults.silent = 5
        checks = doctor.serial_link_checks("base", cfg.base, cfg)
        assert checks[1].status == "fail" and "baud rate" in checks[1].fix


def test_socketcan_interface_missing() -> None:
    checks = doctor.can_link_checks("base", *_base("base:\n  plugin: tmcl_can\n  params:\n"
                                                   "    transport: {channel: cannope7}\n"))
    assert [(c.name, c.status, c.detail) for c in checks] == [
        ("base CAN socketcan cannope7", "fail", "no such network interface")]
    assert "modprobe" in checks[0].fix
    checks = doctor.can_link_checks("base", *_base(
        "base:\n  plugin: tmcl_can\n  params:\n    transport: {interface: nosuch, channel: x}\n"))
    assert [(c.status, c.detail) for c in checks] == [
        ("fail", "python-can has no interface 'nosuch'")]
    assert "virtual" in checks[0].fix


def test_ethercat_capability(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ethercat, "has_cap_net_raw", lambda: False)
    checks = doctor.ethercat_link_checks("base", *_base("base:\n  plugin: ethercat\n  params:\n"
                                                        "    transport: {interface: lo}\n"))
    by = {c.name: c for c in checks}
    assert by["base EtherCAT interface lo"].status == "ok"
    assert by["base EtherCAT CAP_NET_RAW"].status == "fail"
    assert "AmbientCapabilities=CAP_NET_RAW" in by["base EtherCAT CAP_NET_RAW"].fix


class _Base(BaseDriver):
    def read(self) -> BaseSample:
        t = MonotonicClock().now_ns()
        return BaseSample(WheelState(t, REMOTE, (0,) * 4, (0.0,) * 4, (0.0,) * 4),
                          Odometry(t, REMOTE, 0.0, 0.0, 0.0))


def _shim_checks(yaml: str) -> list[Check]:
    """The shim plugins' checks among all the device checks of the config (the camera is
    simulated: its checks are the sim's)."""
    return [c for c in device_checks(_cfg(yaml)) if " shim " in c.name]


def test_shim_reachable_or_not() -> None:
    with ShimServer(_Base(), None, clock=MonotonicClock(), port=0) as srv:
        port = srv.address[1]
        yaml = f"base:\n  plugin: shim\n  params: {{port: {port}}}\narm:\n  plugin: shim\n" \
               f"  params: {{port: {port}}}\n"
        checks = _shim_checks(yaml)
        assert [(c.name, c.status) for c in checks] == [(f"base shim at 127.0.0.1:{port}", "ok")]
    checks = _shim_checks(yaml)
    assert [(c.name, c.status) for c in checks] == [(f"base shim at 127.0.0.1:{port}", "fail")]
    assert "youbotloc shim --bind" in checks[0].fix


def test_ros2_link_through_the_plugin_hook(monkeypatch: pytest.MonkeyPatch) -> None:
    yaml = "base: {plugin: ros2}\narm: {plugin: ros2}\ncamera: {plugin: replay}\n"
    monkeypatch.setattr(ros2, "ros_unavailable", lambda *mods: "no module named 'rclpy'")
    checks = [c for c in device_checks(_cfg(yaml)) if "ROS 2" in c.name]
    assert [(c.name, c.status, c.detail) for c in checks] == [
        ("base ROS 2", "fail", "no module named 'rclpy'")], "the arm shares the base's node"
    assert checks[0].fix == ros2.HINT
    monkeypatch.setattr(ros2, "ros_unavailable", lambda *mods: None)
    checks = [c for c in device_checks(_cfg(yaml)) if "ROS 2" in c.name]
    assert [(c.name, c.status) for c in checks] == [("base ROS 2", "ok")]


def test_every_link_check_leaves_out_the_arm_on_the_base_link() -> None:
    cfg = _cfg("base: {plugin: sim}\n")
    for fn in (doctor.serial_link_checks, doctor.can_link_checks, doctor.ethercat_link_checks,
               shim_client.shim_link_checks, ros2.ros2_link_checks):
        assert fn("arm", cfg.arm, dataclasses.replace(cfg, base=cfg.arm)) == [], fn
