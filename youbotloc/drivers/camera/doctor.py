"""``youbotloc doctor`` checks for the camera: cameras found, the configured node, permissions,
USB speed against the mode, the calibration file, and a replay source. Nothing is opened."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from youbotloc.config import Config
from youbotloc.doctor import Check
from youbotloc.drivers.camera import discovery, zed
from youbotloc.errors import YoubotlocError


def doctor_checks(cfg: Config, *, sysfs_root: str | Path = discovery.SYSFS_ROOT,
                  dev_root: str | Path = discovery.DEV_ROOT) -> list[Check]:
    """The camera checks for ``cfg`` (the roots are for tests)."""
    plugin = cfg.camera.plugin
    devices = [d for d in discovery.scan(sysfs_root, dev_root) if d.is_capture_node]
    out: list[Check] = []
    if devices:
        out.append(Check("cameras found", "ok", "; ".join(d.describe() for d in devices)))
    elif plugin == "v4l2":
        out.append(Check("cameras found", "warn", "no V4L2 capture device",
                         "plug the ZED into a USB 3 port; `lsusb -d 2b03:` should list it"))
    else:
        out.append(Check("cameras found", "skip", f"none (camera plugin is {plugin})"))
    if plugin == "v4l2":
        out += _v4l2_checks(cfg, Path(sysfs_root), Path(dev_root))
    elif plugin == "replay":
        out += _replay_checks(cfg)
    return out


def _params(cfg: Config) -> tuple[Any, Check | None]:
    from youbotloc import registry
    try:
        cls = registry.load("camera", cfg.camera.plugin)
        params = registry.plugin_config(cls, cfg.camera.params, cfg.source, ("camera", "params"))
    except YoubotlocError as err:
        return None, Check(f"camera {cfg.camera.plugin} params", "fail", str(err),
                           "fix the camera section of the config file")
    return params, None


def _v4l2_checks(cfg: Config, sysfs_root: Path, dev_root: Path) -> list[Check]:
    params, bad = _params(cfg)
    if bad is not None:
        return [bad]
    out: list[Check] = []
    mode = params.zed_mode()
    device = "" if params.device is None else str(params.device).strip()
    info: discovery.VideoDevice | None
    if device:
        node = str(dev_root / f"video{int(device)}") if device.isdigit() else (
            str(dev_root / device) if device.startswith("video") else device)
        if not os.path.exists(node):
            out.append(Check("camera device", "fail", f"{node} does not exist",
                             "check the cable; `ls -l /dev/v4l/by-id/` names the cameras, or "
                             "leave camera.params.device empty to find the ZED by its USB ids"))
            return out
        info = discovery.info_for_node(node, sysfs_root, dev_root)
        what = info.describe() if info else node
        out.append(Check("camera device", "ok", what))
    else:
        serial = None if params.serial is None else str(params.serial)
        info = discovery.find_zed(sysfs_root, dev_root, serial)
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


def _replay_checks(cfg: Config) -> list[Check]:
    from youbotloc.record.replay import plan_replay
    params, bad = _params(cfg)
    if bad is not None:
        return [bad]
    try:
        plan = plan_replay(params.path, params.fps)
    except YoubotlocError as err:
        return [Check("replay source", "fail", str(err),
                      "point camera.params.path at a session folder, an image folder or a video")]
    if plan.kind == "video":
        return [Check("replay source", "ok", f"video {plan.path}")]
    idx = f", times from {plan.index_file}" if plan.index_file else f", {plan.fps:g} fps"
    missing = sum(1 for it in plan.items if it.file is not None and not it.file.is_file())
    if missing:
        return [Check("replay source", "warn",
                      f"{len(plan.items)} frames{idx}; {missing} listed files are missing",
                      "the session was cut short or files were moved; they are skipped")]
    return [Check("replay source", "ok", f"{len(plan.items)} frames{idx}")]
