"""``youbotloc doctor`` checks for the base/arm links: serial ports, CAN buses, EtherCAT.

Each ``*_link_checks(kind, spec, cfg) -> list[Check]`` here is what one plugin family's
:meth:`~youbotloc.interfaces.Device.doctor_checks` hook returns: ``youbotloc doctor`` calls the
hook of the class configured for the section ``kind`` (``base`` or ``arm``) as ``spec``. The
shim's and ROS 2's checks live beside their drivers (:func:`youbotloc.drivers.shim.client.
shim_link_checks`, :func:`youbotloc.drivers.ros2.ros2_link_checks`), which import this module
for :func:`same_link_as_base`; this module imports no driver that imports it.

Each check says what is wrong and how to fix it; nothing here moves a motor (serial modules
are only asked for a global parameter, the shim only gets a HELLO). The arm's checks are left
out when the arm shares the base's link (:func:`same_link_as_base`): one link, one report.
"""

from __future__ import annotations

import grp
import os
from pathlib import Path
from typing import Any

from youbotloc.config import Config, PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers import ethercat
from youbotloc.drivers.tmcl import Command, GlobalParam
from youbotloc.drivers.transport import SerialTmclTransport, SerialTransportConfig
from youbotloc.errors import YoubotlocError

SYS_NET = Path("/sys/class/net")


def _transport(spec: PluginSpec) -> dict[str, Any]:
    t = spec.params.get("transport", {}) if isinstance(spec.params, dict) else {}
    return t if isinstance(t, dict) else {}


def same_link_as_base(kind: str, spec: PluginSpec, cfg: Config) -> bool:
    """True for the arm section when it names the base's plugin on the base's link (transport,
    host and port): the base's checks already cover it."""
    return (kind == "arm" and spec.plugin == cfg.base.plugin
            and _transport(spec) == _transport(cfg.base)
            and spec.params.get("host") == cfg.base.params.get("host")
            and spec.params.get("port") == cfg.base.params.get("port"))


def serial_link_checks(kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
    """TMCL over RS-485/USB: the port exists and is writable, and module 1 answers."""
    if same_link_as_base(kind, spec, cfg):
        return []
    t = _transport(spec)
    port = str(t.get("port", SerialTransportConfig.port))
    name = f"{kind} serial port {port}"
    if "://" in port:
        return [Check(name, "skip", "a pyserial URL; not checked")]
    if not os.path.exists(port):
        return [Check(name, "fail", "does not exist",
                      "plug in the RS-485/USB adapter; list candidates with "
                      "'ls /dev/serial/by-id/' and set transport.port")]
    if not os.access(port, os.R_OK | os.W_OK):
        try:
            group = grp.getgrgid(os.stat(port).st_gid).gr_name
        except (KeyError, OSError):
            group = "dialout"
        return [Check(name, "fail", "no read/write permission",
                      f"sudo usermod -aG {group} $USER, then log in again")]
    return [Check(name, "ok"), _probe_serial(kind, port, t)]


def _probe_serial(kind: str, port: str, t: dict[str, Any]) -> Check:
    modules = [1]
    baud = int(t.get("baudrate", 9600))
    name = f"{kind} TMCL module on {port} at {baud} baud"
    try:
        with SerialTmclTransport(port, baudrate=baud, reply_timeout_s=0.2, retries=0) as tr:
            for m in modules:
                tr.request(m, Command.GGP, GlobalParam.SERIAL_ADDRESS, 0)
    except YoubotlocError as err:
        return Check(name, "fail", str(err),
                     "check power, the module address and the baud rate (global parameter 65; "
                     "sources disagree between 9600 and 115200)")
    return Check(name, "ok", "module 1 answers")


def can_link_checks(kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
    """TMCL over CAN: the SocketCAN interface is up, or python-can knows the interface."""
    if same_link_as_base(kind, spec, cfg):
        return []
    t = _transport(spec)
    iface = str(t.get("interface", "socketcan"))
    channel = str(t.get("channel", "can0"))
    name = f"{kind} CAN {iface} {channel}"
    if iface == "socketcan":
        d = SYS_NET / channel
        if not d.exists():
            return [Check(name, "fail", "no such network interface",
                          "load the adapter's driver (e.g. modprobe peak_usb / gs_usb) and check "
                          "'ip link'")]
        state = (d / "operstate").read_text().strip() if (d / "operstate").exists() else "?"
        flags = (d / "flags").read_text().strip() if (d / "flags").exists() else "0x0"
        if state == "down" or not int(flags, 16) & 1:
            bitrate = t.get("bitrate") or 1000000
            return [Check(name, "fail", f"interface is {state}",
                          f"sudo ip link set {channel} up type can bitrate {bitrate}")]
        return [Check(name, "ok", f"state {state}")]
    try:
        import can
        can.BusABC  # noqa: B018 - python-can importable
        from can.interfaces import BACKENDS
    except ImportError as err:
        return [Check(name, "fail", f"python-can missing: {err}", "pip install python-can")]
    if iface not in BACKENDS:
        return [Check(name, "fail", f"python-can has no interface {iface!r}",
                      f"choose one of: {', '.join(sorted(BACKENDS))}")]
    return [Check(name, "ok", "interface known to python-can (not opened)")]


def ethercat_link_checks(kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
    """EtherCAT: pysoem installed, the interface exists, this process has CAP_NET_RAW."""
    if same_link_as_base(kind, spec, cfg):
        return []
    t = _transport(spec)
    iface = str(t.get("interface", "eth0"))
    out = []
    try:
        import pysoem  # noqa: F401
    except ImportError:
        out.append(Check(f"{kind} EtherCAT pysoem", "fail", "pysoem is not installed",
                         "pip install 'youbotloc[ethercat]'"))
    if not (SYS_NET / iface).exists():
        out.append(Check(f"{kind} EtherCAT interface {iface}", "fail", "no such interface",
                         "set transport.interface to the port the youBot is cabled to "
                         "('ip link' lists them)"))
    else:
        out.append(Check(f"{kind} EtherCAT interface {iface}", "ok"))
    if ethercat.has_cap_net_raw():
        out.append(Check(f"{kind} EtherCAT CAP_NET_RAW", "ok"))
    else:
        out.append(Check(f"{kind} EtherCAT CAP_NET_RAW", "fail",
                         "this process cannot open raw sockets", ethercat.PERMISSION_HINT))
    return out
