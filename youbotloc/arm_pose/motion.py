"""Safe arm motion: check, plan, stream the trajectory, verify the result.

:func:`move_to` is what ``arm-pose go`` (and anything else that moves the arm) calls. In order:

1. read the arm; refuse an uncalibrated arm or one with motor error flags (:class:`SafetyError`,
   :class:`DeviceStatusError`);
2. check the target against the joint limits shrunk by the margin; a refused target raises
   :class:`SafetyError` naming the joint and the limit, **before any motion frame is sent**;
3. plan one synchronised, speed-limited trajectory for all joints (:mod:`.planner`);
4. stream its set-points at ``command_rate_hz``, reading the arm after each one: error flags, a
   joint that falls too far behind the trajectory, or the timeout stop the arm and raise;
   ``KeyboardInterrupt`` (Ctrl-C) or a set ``cancel`` event stop it too;
5. hold the target until every joint is within the tolerance, then report the residual.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from youbotloc.arm_pose.planner import Trajectory, plan_move
from youbotloc.clock import Clock, Rate, ns_to_s, s_to_ns
from youbotloc.config.arm import ArmSafetyConfig
from youbotloc.errors import DeviceStatusError, DeviceTimeoutError, SafetyError
from youbotloc.types import JointState
from youbotloc.youbot.limits import (
    Limits,
    check_target,
    intersect_limits,
    joint_name,
    limit_table,
)
from youbotloc.youbot.motors import fault_names

if TYPE_CHECKING:  # arm_pose imports only the core at run time
    from youbotloc.interfaces import ArmDriver

log = logging.getLogger(__name__)

def error_report(state: JointState) -> str | None:
    """``None`` when no joint has an error flag, else ``"arm_joint_2: OVER_CURRENT, ..."``."""
    parts = []
    for j, flags in enumerate(state.error_flags):
        bad = fault_names(int(flags))
        if bad:
            parts.append(f"{joint_name(j)}: {', '.join(bad)}")
    return "; ".join(parts) or None


def move_limits(arm: ArmDriver, safety: ArmSafetyConfig) -> Limits:
    """The limits a move is checked against (before the margin): what the arm enforces,
    intersected with the configured table or ``limits_rad``."""
    table = safety.limits_rad if safety.limits_rad is not None else limit_table(safety.limits)
    return intersect_limits(tuple(arm.limits()), table)


@dataclass(frozen=True)
class MovePlan:
    """What a move will do, for ``--dry-run`` and the confirmation prompt."""

    start: tuple[float, ...]
    target: tuple[float, ...]
    trajectory: Trajectory
    limits: Limits
    margin_rad: float
    max_speed_rad_s: float


@dataclass(frozen=True)
class MoveResult:
    """How a move ended.

    Attributes:
        target: the commanded final angles.
        final: the angles read at the end.
        residual_rad: ``final - target`` per joint.
        duration_s: time from the first set-point to the end (on the controller's clock).
        frames_sent: how many position set-points were sent.
        reached: every joint within the tolerance.
    """

    target: tuple[float, ...]
    final: tuple[float, ...]
    residual_rad: tuple[float, ...]
    duration_s: float
    frames_sent: int
    reached: bool

    @property
    def max_residual_rad(self) -> float:
        return float(max(abs(r) for r in self.residual_rad))


def prepare_move(arm: ArmDriver, target: Sequence[float], safety: ArmSafetyConfig, *,
                 speed_rad_s: float | None = None,
                 state: JointState | None = None) -> MovePlan:
    """Every check that must pass before a motion frame may be sent, and the plan.

    Raises:
        SafetyError: uncalibrated arm, target outside the limits and margin, bad speed.
        DeviceStatusError: a joint reports a motor error flag.
    """
    speed = safety.max_speed_rad_s if speed_rad_s is None else float(speed_rad_s)
    if not 0.0 < speed <= safety.max_speed_rad_s:
        raise SafetyError(f"speed {speed} rad/s is outside (0, {safety.max_speed_rad_s}] rad/s "
                          "(arm_safety.max_speed_rad_s)")
    state = arm.read() if state is None else state
    if not state.calibrated:
        raise SafetyError("the arm is not calibrated: refusing to move it (calibrate the "
                          "joints against their end stops first, e.g. with youbot_driver's "
                          "calibration, then retry)")
    errors = error_report(state)
    if errors:
        raise DeviceStatusError(f"motor error flags set, refusing to move: {errors}")
    limits = move_limits(arm, safety)
    target_t = tuple(float(x) for x in target)
    check_target(target_t, limits, safety.margin_rad)
    start = tuple(float(x) for x in state.position_rad)
    trajectory = plan_move(start, target_t, speed, safety.max_accel_rad_s2)
    return MovePlan(start, target_t, trajectory, limits, safety.margin_rad, speed)


def move_to(arm: ArmDriver, target: Sequence[float], safety: ArmSafetyConfig, clock: Clock, *,
            speed_rad_s: float | None = None, timeout_s: float | None = None,
            cancel: threading.Event | None = None,
            progress: Callable[[float, JointState], None] | None = None,
            plan: MovePlan | None = None) -> MoveResult:
    """Move the arm to ``target`` safely (see the module docstring for the steps).

    Args:
        arm: an open arm driver.
        target: five joint angles, radians.
        safety: limits, margin, speed, acceleration, tolerance, timeout, command rate.
        clock: the clock the set-points are paced on (``ctx.clock``).
        speed_rad_s: a lower speed than ``safety.max_speed_rad_s``.
        timeout_s: overrides ``safety.move_timeout_s``.
        cancel: set from another thread to stop the move (raises ``KeyboardInterrupt``).
        progress: called after each read with the fraction of the trajectory done.
        plan: a plan from :func:`prepare_move` (checks are run again on a fresh read).

    Returns:
        The result; ``reached`` is always true (otherwise an error is raised).

    Raises:
        SafetyError, DeviceStatusError: refused before moving, or error flags while moving.
        DeviceTimeoutError: not every joint reached the target within the timeout (stall).
        KeyboardInterrupt: interrupted; the arm was told to stop first.
    """
    speed = plan.max_speed_rad_s if plan is not None and speed_rad_s is None else speed_rad_s
    plan = prepare_move(arm, target, safety, speed_rad_s=speed)
    traj = plan.trajectory
    timeout = safety.move_timeout_s if timeout_s is None else float(timeout_s)
    if timeout <= 0:
        raise SafetyError(f"timeout must be positive, got {timeout}")
    tol = safety.tolerance_rad
    goal = np.asarray(plan.target)
    log.debug("moving arm: %.2f s trajectory, peak %.3f rad/s", traj.duration_s,
             max(traj.peak_speed_rad_s))
    rate = Rate(clock, safety.command_rate_hz)
    frames = 0
    t0 = clock.now_ns()
    deadline = t0 + s_to_ns(timeout)
    last_state: JointState | None = None
    try:
        while True:
            if cancel is not None and cancel.is_set():
                raise KeyboardInterrupt("arm move cancelled")
            now = clock.now_ns()
            t = ns_to_s(now - t0)
            q_cmd = traj.sample(min(t, traj.duration_s))
            arm.command_positions(tuple(float(x) for x in q_cmd))
            frames += 1
            state = arm.read()
            last_state = state
            q = _check_step(state, q_cmd, safety)
            if progress is not None:
                progress(min(1.0, t / traj.duration_s) if traj.duration_s > 0 else 1.0, state)
            if t >= traj.duration_s and np.all(np.abs(q - goal) <= tol):
                break
            if now >= deadline:
                off = np.abs(q - goal)
                bad = [f"{joint_name(j)} off by {off[j]:.4f} rad" for j in range(len(off))
                       if off[j] > tol]
                raise DeviceTimeoutError(
                    f"the arm did not reach the target within {timeout:g} s "
                    f"(tolerance {tol} rad): {', '.join(bad)}; move stopped")
            rate.sleep()
    except BaseException:  # errors, Ctrl-C, anything: stop the arm first
        _safe_stop(arm)
        raise
    assert last_state is not None
    final = tuple(float(x) for x in last_state.position_rad)
    residual = tuple(float(f - g) for f, g in zip(final, plan.target))
    return MoveResult(plan.target, final, residual, ns_to_s(clock.now_ns() - t0), frames, True)


def _check_step(state: JointState, q_cmd: np.ndarray, safety: ArmSafetyConfig) -> np.ndarray:
    """One read during a move: the joint angles, unless a motor reports an error or a joint
    lags its set-point by more than ``max_tracking_error_rad`` (blocked or stalled).

    Raises:
        DeviceStatusError: error flags, or a joint that does not follow.
    """
    errors = error_report(state)
    if errors:
        raise DeviceStatusError(f"motor error flags during the move: {errors}")
    q = np.asarray(state.position_rad, dtype=float)
    lag = np.abs(q - q_cmd)
    if safety.max_tracking_error_rad > 0 and np.max(lag) > safety.max_tracking_error_rad:
        j = int(np.argmax(lag))
        raise DeviceStatusError(
            f"{joint_name(j)} is {lag[j]:.3f} rad behind its trajectory (more than "
            f"arm_safety.max_tracking_error_rad = {safety.max_tracking_error_rad}): "
            "blocked or stalled, move stopped")
    return q


def _safe_stop(arm: ArmDriver) -> None:
    try:
        arm.stop()
    except Exception:  # the original error matters more; stop was best effort
        log.exception("could not stop the arm")
