"""The logic of ``youbotloc arm-pose``: list, show, go, save (no argparse here).

Each function takes an open :class:`~youbotloc.interfaces.ArmDriver` (where it needs one), the
set-up and a text stream to write to, and returns a result object the CLI can also print as
JSON. Anything refused raises a :class:`~youbotloc.errors.YoubotlocError` with one line.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from youbotloc.arm_pose.motion import (
    MovePlan,
    MoveResult,
    error_report,
    move_limits,
    move_to,
    prepare_move,
)
from youbotloc.arm_pose.poses import PoseDistance, check_name, distances, get_pose, save_pose
from youbotloc.clock import Clock
from youbotloc.config import Config
from youbotloc.errors import SafetyError, UsageError
from youbotloc.types import ARM_JOINTS, JointState
from youbotloc.youbot.kinematics import camera_in_base, matrix_to_rpy, mount_from_config
from youbotloc.youbot.limits import check_target, joint_name, limit_table
from youbotloc.youbot.motors import flag_names

if TYPE_CHECKING:  # arm_pose imports only the core at run time
    from youbotloc.interfaces import ArmDriver


def _fmt_q(q: tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(f"{v:+.4f}" for v in q) + "]"


@dataclass(frozen=True)
class PoseRow:
    """One named pose for ``list``: its angles and whether it passes the configured limits."""

    name: str
    q: tuple[float, ...]
    problem: str | None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "q_rad": list(self.q), "ok": self.problem is None,
                "problem": self.problem}


def list_poses(cfg: Config) -> list[PoseRow]:
    """The named poses, each checked against the configured limit table and margin.

    The arm's own limits are not known without opening it; ``go`` checks those too.
    """
    safety = cfg.arm_safety
    table = safety.limits_rad if safety.limits_rad is not None else limit_table(safety.limits)
    rows = []
    for name, q in cfg.arm_poses.items():
        qt = tuple(float(x) for x in q)
        try:
            check_target(qt, table, safety.margin_rad)
            problem = None
        except SafetyError as err:
            problem = str(err)
        rows.append(PoseRow(name, qt, problem))
    return rows


def format_list(rows: list[PoseRow]) -> str:
    """``list`` as text: one line per pose, radians and degrees."""
    width = max((len(r.name) for r in rows), default=4)
    lines = []
    for r in rows:
        deg = ", ".join(f"{math.degrees(v):+7.2f}" for v in r.q)
        mark = "" if r.problem is None else f"   OUT OF LIMITS: {r.problem}"
        lines.append(f"{r.name:<{width}}  {_fmt_q(r.q)} rad  ({deg}) deg{mark}")
    return "\n".join(lines)


@dataclass(frozen=True)
class ShowReport:
    """``show``: the arm now, how far it is from each pose, and where the camera is."""

    state: JointState
    distances: list[PoseDistance]
    t_base_cam: np.ndarray
    tolerance_rad: float

    @property
    def camera_xyz(self) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in self.t_base_cam[:3, 3])
        return x, y, z

    @property
    def camera_rpy(self) -> tuple[float, float, float]:
        return matrix_to_rpy(self.t_base_cam)

    @property
    def camera_heading_rad(self) -> float:
        """Heading of the optical axis in the base frame (0 = forward, CCW positive)."""
        zx, zy = float(self.t_base_cam[0, 2]), float(self.t_base_cam[1, 2])
        return math.atan2(zy, zx)

    @property
    def camera_tilt_rad(self) -> float:
        """Elevation of the optical axis: negative looks down."""
        z = self.t_base_cam[:3, 2]
        return math.atan2(float(z[2]), math.hypot(float(z[0]), float(z[1])))

    @property
    def at_pose(self) -> str | None:
        """The named pose the arm is at within the tolerance, if any."""
        if self.distances and self.distances[0].max_abs_rad <= self.tolerance_rad:
            return self.distances[0].name
        return None

    def to_dict(self) -> dict[str, Any]:
        s = self.state
        return {
            "t_ns": s.t_ns, "clock": s.clock, "calibrated": s.calibrated,
            "q_rad": list(s.position_rad), "velocity_rad_s": list(s.velocity_rad_s),
            "error_flags": [{"joint": joint_name(j), "value": int(f), "names": flag_names(int(f))}
                            for j, f in enumerate(s.error_flags)],
            "at_pose": self.at_pose,
            "distances": [{"name": d.name, "max_abs_rad": d.max_abs_rad, "norm_rad": d.norm_rad,
                           "worst_joint": joint_name(d.worst_joint)} for d in self.distances],
            "camera_in_base": {"xyz_m": list(self.camera_xyz), "rpy_rad": list(self.camera_rpy),
                               "heading_rad": self.camera_heading_rad,
                               "tilt_rad": self.camera_tilt_rad,
                               "matrix": self.t_base_cam.tolist()},
        }


def show(arm: ArmDriver, cfg: Config) -> ShowReport:
    """Read the arm once and relate it to the named poses and the camera mount."""
    state = arm.read()
    q = tuple(float(x) for x in state.position_rad)
    t = camera_in_base(q, mount_from_config(cfg.camera_mount))
    return ShowReport(state, distances(q, cfg.arm_poses), np.asarray(t),
                      cfg.arm_safety.tolerance_rad)


def format_show(r: ShowReport) -> str:
    """``show`` as text."""
    s = r.state
    lines = [f"calibrated: {'yes' if s.calibrated else 'NO (the arm will not be moved)'}"]
    lines.append("joint          angle [rad]   [deg]     flags")
    for j, name in enumerate(ARM_JOINTS):
        flags = int(s.error_flags[j]) if j < len(s.error_flags) else 0
        names = ", ".join(flag_names(flags)) or "-"
        q = s.position_rad[j]
        lines.append(f"{name:<13} {q:+11.4f} {math.degrees(q):+8.2f}     {names}")
    errors = error_report(s)
    if errors:
        lines.append(f"MOTOR ERRORS: {errors}")
    lines.append(f"at pose: {r.at_pose or 'none'} (tolerance {r.tolerance_rad} rad)")
    lines.append("distance to the named poses (largest joint error, norm):")
    for d in r.distances:
        lines.append(f"  {d.name:<12} {d.max_abs_rad:8.4f} rad on {joint_name(d.worst_joint)},"
                     f" norm {d.norm_rad:.4f} rad")
    x, y, z = r.camera_xyz
    roll, pitch, yaw = r.camera_rpy
    lines.append(f"camera in base_link: xyz = ({x:+.4f}, {y:+.4f}, {z:+.4f}) m, "
                 f"rpy = ({roll:+.4f}, {pitch:+.4f}, {yaw:+.4f}) rad")
    lines.append(f"  optical axis: heading {math.degrees(r.camera_heading_rad):+.1f} deg, "
                 f"tilt {math.degrees(r.camera_tilt_rad):+.1f} deg")
    return "\n".join(lines)


def format_plan(name: str, plan: MovePlan) -> str:
    """The plan of a move, for ``--dry-run`` and before confirming."""
    traj = plan.trajectory
    lines = [f"move to {name!r}: {traj.duration_s:.2f} s at up to {plan.max_speed_rad_s} rad/s "
             f"(margin {plan.margin_rad} rad from the limits)"]
    lines.append("joint          from [rad]   to [rad]   change    limits [rad]")
    for j, jn in enumerate(ARM_JOINTS):
        lo, hi = plan.limits[j]
        lines.append(f"{jn:<13} {plan.start[j]:+10.4f} {plan.target[j]:+10.4f} "
                     f"{plan.target[j] - plan.start[j]:+9.4f}    [{lo:+.4f}, {hi:+.4f}]")
    return "\n".join(lines)


def format_result(name: str, result: MoveResult) -> str:
    """The outcome of a move: where each joint ended and its residual."""
    worst = int(np.argmax(np.abs(result.residual_rad)))
    lines = [f"reached {name!r} in {result.duration_s:.2f} s ({result.frames_sent} set-points); "
             f"largest residual {result.max_residual_rad:.4f} rad on {joint_name(worst)}"]
    for j, jn in enumerate(ARM_JOINTS):
        lines.append(f"  {jn:<13} {result.final[j]:+.4f} rad  residual "
                     f"{result.residual_rad[j]:+.5f} rad")
    return "\n".join(lines)


def go(arm: ArmDriver, cfg: Config, clock: Clock, name: str, out: TextIO, *,
       yes: bool = False, dry_run: bool = False, timeout_s: float | None = None,
       speed_rad_s: float | None = None, confirm: Callable[[str], bool] | None = None,
       cancel: threading.Event | None = None) -> MovePlan | MoveResult:
    """Move the arm to the named pose, safely (see :func:`youbotloc.arm_pose.motion.move_to`).

    Args:
        arm: the open arm.
        cfg: the set-up (poses, arm_safety).
        clock: the clock set-points are paced on.
        name: the pose.
        out: where the plan and the result are written.
        yes: skip the confirmation.
        dry_run: print the plan, send nothing, return it.
        timeout_s: overrides ``arm_safety.move_timeout_s``.
        speed_rad_s: a lower speed than ``arm_safety.max_speed_rad_s``.
        confirm: asks the user (gets the question, returns the answer); required unless
            ``yes`` or ``dry_run``.
        cancel: set from another thread to stop the move.

    Returns:
        The plan (dry run) or the move's result.

    Raises:
        SafetyError: the target is outside the limits and margin, the arm is not calibrated,
            the user declined; nothing was sent.
    """
    target = get_pose(cfg.arm_poses, name)
    if timeout_s is not None and timeout_s <= 0:
        raise UsageError(f"--timeout must be positive, got {timeout_s}")
    plan = prepare_move(arm, target, cfg.arm_safety, speed_rad_s=speed_rad_s)
    print(format_plan(name, plan), file=out, flush=True)
    if dry_run:
        print("dry run: nothing sent", file=out, flush=True)
        return plan
    if not yes:
        if confirm is None:
            raise UsageError("refusing to move the arm without confirmation: not on a "
                             "terminal; pass --yes")
        if not confirm(f"Move the arm to {name!r} now? [y/N] "):
            raise SafetyError("move cancelled by the user; nothing was sent")
    result = move_to(arm, target, cfg.arm_safety, clock, speed_rad_s=plan.max_speed_rad_s,
                     timeout_s=timeout_s, cancel=cancel)
    print(format_result(name, result), file=out, flush=True)
    return result


def save(arm: ArmDriver, cfg: Config, name: str, out: TextIO, *, path: Path | None = None,
         force: bool = False) -> tuple[float, ...]:
    """Store the arm's current angles as pose ``name`` in the set-up file.

    Raises:
        UsageError: no config file (the embedded default cannot be edited), bad name, the pose
            exists and ``force`` is false.
        SafetyError: the arm is not calibrated (its angles would be meaningless).
    """
    check_name(name)
    target = path if path is not None else cfg.path
    if target is None:
        raise UsageError("save needs a set-up file: pass --config FILE (the embedded default "
                         "cannot be edited)")
    state = arm.read()
    if not state.calibrated:
        raise SafetyError("the arm is not calibrated: its joint angles are not worth saving")
    q = tuple(round(float(x), 6) for x in state.position_rad)
    try:
        check_target(q, move_limits(arm, cfg.arm_safety), cfg.arm_safety.margin_rad)
    except SafetyError as err:
        print(f"warning: 'arm-pose go {name}' will refuse this pose: {err}", file=out)
    previous = save_pose(target, name, q, overwrite=force)
    if previous is None:
        print(f"saved pose {name!r} = {_fmt_q(q)} rad to {target}", file=out)
    else:
        print(f"replaced pose {name!r}: {_fmt_q(previous)} -> {_fmt_q(q)} rad in {target}",
              file=out)
    return q
