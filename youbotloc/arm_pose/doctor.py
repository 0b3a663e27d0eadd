"""``youbotloc doctor`` checks for the arm: poses within limits, calibrated, no motor errors,
at the viewing pose."""

from __future__ import annotations

import logging

from youbotloc.arm_pose.command import list_poses
from youbotloc.arm_pose.motion import error_report
from youbotloc.arm_pose.poses import distances
from youbotloc.config import Config
from youbotloc.doctor import Check
from youbotloc.registry import DeviceContext, create

log = logging.getLogger(__name__)


def pose_checks(cfg: Config) -> list[Check]:
    """Every named pose passes the configured limits and margin (no arm needed)."""
    bad = [r for r in list_poses(cfg) if r.problem is not None]
    if not bad:
        return [Check("arm poses within limits", "ok",
                      f"{len(cfg.arm_poses)} poses, margin {cfg.arm_safety.margin_rad} rad")]
    return [Check(f"arm pose {r.name} within limits", "fail", r.problem or "",
                  f"fix arm_poses.{r.name} in the config or re-save it with "
                  f"'youbotloc arm-pose save {r.name} --force'") for r in bad]


def arm_checks(cfg: Config) -> list[Check]:
    """Open the arm once: calibrated, error flags, distance to the viewing pose."""
    try:
        arm = create("arm", cfg.arm, DeviceContext(cfg))
        with arm:
            state = arm.read()
    except Exception as err:  # doctor reports, never crashes
        return [Check(f"arm ({cfg.arm.plugin}) readable", "fail", str(err),
                      "check the arm section of the config, cabling and power")]
    out = [Check(f"arm ({cfg.arm.plugin}) readable", "ok")]
    if state.calibrated:
        out.append(Check("arm calibrated", "ok"))
    else:
        out.append(Check("arm calibrated", "fail", "the joints report no calibration",
                         "calibrate the arm against its end stops (youbot_driver's "
                         "calibration) before using arm-pose or recording"))
    errors = error_report(state)
    if errors:
        out.append(Check("arm motor errors", "fail", errors,
                         "clear the fault (power-cycle the arm, let it cool down), then retry"))
    else:
        out.append(Check("arm motor errors", "ok", "none"))
    if "viewing" in cfg.arm_poses:
        d = {x.name: x for x in distances(state.position_rad, cfg.arm_poses)}["viewing"]
        tol = cfg.arm_safety.tolerance_rad
        detail = f"largest joint error {d.max_abs_rad:.4f} rad (tolerance {tol} rad)"
        if d.max_abs_rad <= tol:
            out.append(Check("arm at viewing pose", "ok", detail))
        else:
            out.append(Check("arm at viewing pose", "warn", detail,
                             "run 'youbotloc arm-pose go viewing' before recording or running"))
    return out


def doctor_checks(cfg: Config) -> list[Check]:
    """The arm's doctor checks."""
    return pose_checks(cfg) + arm_checks(cfg)
