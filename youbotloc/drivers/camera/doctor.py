"""``youbotloc doctor`` checks for the camera. Nothing is opened.

:func:`doctor_checks` is the plugin-independent provider: the V4L2 capture devices on this
machine ("cameras found"). The plugins own the rest through their
:meth:`~youbotloc.interfaces.Device.doctor_checks` hook, which calls the functions here:
:func:`v4l2_checks` (the configured node, permissions, USB speed against the mode, the
calibration file) for ``V4l2Camera``, and :func:`plugin_params` for any of them.

The sysfs and ``/dev`` roots are :data:`discovery.SYSFS_ROOT` / :data:`discovery.DEV_ROOT`,
read when a check runs; the functions take them as arguments for tests. The replay camera's
check reads the session format and lives with it (:mod:`youbotloc.record.replay`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from youbotloc import registry
from youbotloc.config import Config, PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers.camera import discovery, zed
from youbotloc.errors import YoubotlocError

CAMERAS_FOUND = "cameras found"


def _roots(sysfs_root: str | Path | None, dev_root: str | Path | None) -> tuple[Path, Path]:
    return (Path(discovery.SYSFS_ROOT if sysfs_root is None else sysfs_root),
            Path(discovery.DEV_ROOT if dev_root is None else dev_root))


def _capture_nodes(sysfs_root: Path, dev_root: Path) -> list[discovery.VideoDevice]:
    return [d for d in discovery.scan(sysfs_root, dev_root) if d.is_capture_node]


def doctor_checks(cfg: Config, *, sysfs_root: str | Path | None = None,
                  dev_root: str | Path | None = None) -> list[Check]:
    """The V4L2 capture devices found, whatever the camera plugin.

    With none found this says ``skip``, unless the configured plugin needs one
    (``uses_v4l2_device`` on its class): then the plugin's own checks report it.
    """
    sys_root, d_root = _roots(sysfs_root, dev_root)
    devices = _capture_nodes(sys_root, d_root)
    if devices:
        return [Check(CAMERAS_FOUND, "ok", "; ".join(d.describe() for d in devices))]
    if _needs_v4l2_device(cfg.camera.plugin):
        return []
    return [Check(CAMERAS_FOUND, "skip", f"none (camera plugin is {cfg.camera.plugin})")]


def _needs_v4l2_device(plugin: str) -> bool:
    try:
        cls = registry.load_device("camera", plugin)
    except YoubotlocError:
        return False
    return cls.uses_v4l2_device


def plugin_params(cls: type, kind: str, spec: PluginSpec,
                  cfg: Config) -> tuple[Any, Check | None]:
    """The plugin's params parsed from ``spec``, or the failed check that says why not."""
    try:
        params = registry.plugin_config(cls, spec.params, cfg.source, (kind, "params"))
    except YoubotlocError as err:
        return None, Check(f"{kind} {spec.plugin} params", "fail", str(err),
                           f"fix the {kind} section of the config file")
    return params, None


def v4l2_checks(cls: type, kind: str, spec: PluginSpec, cfg: Config, *,
                sysfs_root: str | Path | None = None,
                dev_root: str | Path | None = None) -> list[Check]:
    """The V4L2 camera's checks (``cls``: the plugin class, for its params): a capture device
    at all, the configured node or the ZED by its USB ids, permissions, USB speed against the
    mode, the calibration file."""
    sys_root, d_root = _roots(sysfs_root, dev_root)
    out: list[Check] = []
    if not _capture_nodes(sys_root, d_root):
        out.append(Check(CAMERAS_FOUND, "warn", "no V4L2 capture device",
                         "plug the ZED into a USB 3 port; `lsusb -d 2b03:` should list it"))
    params, bad = plugin_params(cls, kind, spec, cfg)
    if bad is not None:
        return [*out, bad]
    mode = params.zed_mode()
    device = "" if params.device is None else str(params.device).strip()
    info: discovery.VideoDevice | None
    if device:
        node = str(d_root / f"video{int(device)}") if device.isdigit() else (
            str(d_root / device) if device.startswith("video") else device)
        if not os.path.exists(node):
            out.append(Check("camera device", "fail", f"{node} does not exist",
                             "check the cable; `ls -l /dev/v4l/by-id/` names the cameras, or "
                             "leave camera.params.device empty to find the ZED by its USB ids"))
            return out
        info = discovery.info_for_node(node, sys_root, d_root)
        what = info.describe() if info else node
        out.append(Check("camera device", "ok", what))
    else:
        serial = None if params.serial is None else str(params.serial)
        info = discovery.find_zed(sys_root, d_root, serial)
        if info is None:
            want = f" with serial {params.serial}" if params.serial else ""
            out.append(Check("camera device", "fail", f"no ZED{want} found (USB vendor 2b03)",
                             "plug the ZED in (USB 3 for modes above VGA), or set "
                             "camera.params.device to /dev/videoN"))
            return out
        node = info.node
        out.append(Check("camera device", "ok", f"found {info.describe()}"))
    if os.path.exists(node) and not os.access(node, os.R_OK | os.W_OK):
        out.append(Check("camera permissions", "fail", f"cannot open {node} for reading",
                         "sudo usermod -aG video $USER and log in again (the systemd unit "
                         "needs SupplementaryGroups=video)"))
    else:
        out.append(Check("camera permissions", "ok", f"{node} readable"))
    if info is not None and mode is not None:
        if info.usb3 is False and mode.name != "VGA":
            out.append(Check("camera USB speed", "fail",
                             f"{info.model or 'camera'} is on USB 2 ({info.usb_speed_mbps:g} "
                             f"Mbit/s): mode {mode.name} needs USB 3",
                             "plug it into a USB 3 port (blue) with a USB 3 cable, or set "
                             "mode: VGA"))
        elif info.usb3 is False:
            out.append(Check("camera USB speed", "warn", "on USB 2: only VGA works",
                             "use a USB 3 port to keep other modes available"))
        elif info.usb3:
            out.append(Check("camera USB speed", "ok", f"USB 3 ({info.usb_speed_mbps:g} Mbit/s)"))
        if not info.is_zed and params.layout == "sbs":
            out.append(Check("camera model", "warn", f"{info.name!r} is not a Stereolabs camera "
                             f"but layout is sbs", "set layout: mono and mode: WxH for it"))
    out.append(_calibration_check(params, mode, info))
    return out


def _calibration_check(params: Any, mode: zed.ZedMode | None,
                       info: discovery.VideoDevice | None) -> Check:
    if params.calibration is None:
        return Check("camera calibration", "skip", "none configured (frames are not rectified)")
    serial = str(params.serial) if params.serial is not None else (info.serial if info else None)
    try:
        calib = zed.load_calibration(params.calibration, serial)
        if mode is None:
            return Check("camera calibration", "ok", f"{calib.source} (custom mode: not checked)")
        stereo = calib.for_mode(mode)
    except YoubotlocError as err:
        return Check("camera calibration", "fail", str(err),
                     "download SN<serial>.conf from https://calib.stereolabs.com/?SN=<serial>")
    if calib.serial and serial and calib.serial != serial:
        return Check("camera calibration", "fail",
                     f"{calib.source} is for serial {calib.serial}, the camera is {serial}",
                     f"use SN{serial}.conf")
    eye = params.eye
    k = stereo.left if eye == "left" else stereo.right
    return Check("camera calibration", "ok",
                 f"{calib.source} [{mode.calib_key}]: {eye} fx={k.fx:.1f} fy={k.fy:.1f} "
                 f"baseline {stereo.baseline_m * 1000:.1f} mm")
