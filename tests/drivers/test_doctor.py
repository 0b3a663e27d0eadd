"""Doctor checks of the base/arm links."""

from __future__ import annotations

import os

import pytest

from tests.fakes.tmcl_module import PtyTmclServer, youbot_base_modules
from youbotloc.clock import REMOTE, MonotonicClock
from youbotloc.config import loads_config
from youbotloc.drivers import doctor, ethercat
from youbotloc.drivers.shim import ShimServer
from youbotloc.types import BaseSample, Odometry, WheelState


def _cfg(text: str):  # type: ignore[no-untyped-def]
    return loads_config(text, "robot.yaml")


def test_missing_serial_port() -> None:
    checks = doctor.doctor_checks(_cfg("base:\n  plugin: tmcl_serial\n  params:\n"
                                       "    transport: {port: /dev/ttyNOPE9}\n"))
    assert checks[0].status == "fail" and "does not exist" in checks[0].detail
    assert "/dev/serial/by-id" in checks[0].fix


def test_serial_port_answers_and_silent_module() -> None:
    bus = youbot_base_modules()
    with PtyTmclServer(bus) as srv:
        cfg = _cfg(f"base:\n  plugin: tmcl_serial\n  params:\n"
                   f"    transport: {{port: {srv.port}}}\n")
        checks = doctor.doctor_checks(cfg)
        assert [c.status for c in checks] == ["ok", "ok"], checks
        bus[1].faults.silent = 5
        checks = doctor.doctor_checks(cfg)
        assert checks[1].status == "fail" and "baud rate" in checks[1].fix


def test_socketcan_interface_missing() -> None:
    checks = doctor.doctor_checks(_cfg("base:\n  plugin: tmcl_can\n  params:\n"
                                       "    transport: {channel: cannope7}\n"))
    assert checks[0].status == "fail" and "modprobe" in checks[0].fix
    checks = doctor.doctor_checks(_cfg("base:\n  plugin: tmcl_can\n  params:\n"
                                       "    transport: {interface: nosuch, channel: x}\n"))
    assert checks[0].status == "fail" and "virtual" in checks[0].fix


def test_ethercat_capability(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ethercat, "has_cap_net_raw", lambda: False)
    checks = doctor.doctor_checks(_cfg("base:\n  plugin: ethercat\n  params:\n"
                                       "    transport: {interface: lo}\n"))
    by = {c.name: c for c in checks}
    assert by["base EtherCAT interface lo"].status == "ok"
    assert by["base EtherCAT CAP_NET_RAW"].status == "fail"
    assert "AmbientCapabilities=CAP_NET_RAW" in by["base EtherCAT CAP_NET_RAW"].fix


class _Base:
    def read(self) -> BaseSample:
        t = MonotonicClock().now_ns()
        return BaseSample(WheelState(t, REMOTE, (0,) * 4, (0.0,) * 4, (0.0,) * 4),  # type: ignore[arg-type]
                          Odometry(t, REMOTE, 0.0, 0.0, 0.0))


def test_shim_reachable_or_not() -> None:
    with ShimServer(_Base(), None, clock=MonotonicClock(), port=0) as srv:  # type: ignore[arg-type]
        port = srv.address[1]
        yaml = f"base:\n  plugin: shim\n  params: {{port: {port}}}\narm:\n  plugin: shim\n" \
               f"  params: {{port: {port}}}\n"
        checks = doctor.doctor_checks(_cfg(yaml))
        assert len(checks) == 1 and checks[0].status == "ok", checks
    checks = doctor.doctor_checks(_cfg(yaml))
    assert checks[0].status == "fail" and "youbotloc shim --bind" in checks[0].fix


def test_sim_has_no_link_checks() -> None:
    assert doctor.doctor_checks(_cfg("name: x\n")) == []
    assert os.path.exists("/proc/self/status")
