"""The pose guard: is the camera still where the model was trained to see from?

A model is only valid from the viewpoint it was trained from: the arm pose recorded in the
session. The runtime makes a :class:`PoseGuard` with that reference pose and the
``runtime.pose_guard`` settings, checks at start and every ``check_interval_s``, and refuses to
publish (mode ``refuse``) or only warns (mode ``warn``) while the arm is off the pose; ``off``
checks nothing.

>>> guard = PoseGuard(None, (2.95, 0.65, -1.85, 3.25, 2.92), 0.05, "refuse")
>>> guard.check((2.95, 0.65, -1.85, 3.25, 2.92)).ok
True
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from youbotloc.clock import Clock, s_to_ns
from youbotloc.errors import SafetyError, UsageError
from youbotloc.youbot.limits import joint_name

if TYPE_CHECKING:  # arm_pose imports only the core at run time
    from youbotloc.config.runtime import PoseGuardConfig
    from youbotloc.interfaces import ArmDriver
    from youbotloc.types import JointState

log = logging.getLogger(__name__)

GuardMode = Literal["refuse", "warn", "off"]
_MODES = ("refuse", "warn", "off")


@dataclass(frozen=True)
class GuardResult:
    """One check of the arm pose against the reference.

    Attributes:
        ok: every joint within the tolerance (always true in mode ``off``), and calibrated.
        mode: the guard's mode when it checked.
        errors_rad: ``q - reference`` per joint (empty in mode ``off``).
        worst_joint: index of the joint furthest off, ``None`` in mode ``off``.
        max_error_rad: the largest ``|q - reference|``.
        tolerance_rad: the tolerance checked against.
        message: one line for logs and the status output.
        t_ns: stamp of the joint read, if the guard read the arm itself.
        clock: the clock of ``t_ns``.
    """

    ok: bool
    mode: GuardMode
    errors_rad: tuple[float, ...]
    worst_joint: int | None
    max_error_rad: float
    tolerance_rad: float
    message: str
    t_ns: int | None = None
    clock: str | None = None

    @property
    def allow_publish(self) -> bool:
        """Whether the runtime may publish: refused only in mode ``refuse`` when not ok."""
        return self.ok or self.mode != "refuse"

    @property
    def off_joints(self) -> tuple[int, ...]:
        """Indices of the joints outside the tolerance."""
        return tuple(j for j, e in enumerate(self.errors_rad) if abs(e) > self.tolerance_rad)


class PoseGuard:
    """Checks joint angles against the reference viewing pose.

    Args:
        arm: the arm to read for :meth:`check_arm` / :meth:`poll` (``None``: only :meth:`check`).
        reference_q: the pose the model was trained from (five angles, radians).
        tolerance_rad: how far any joint may be from it.
        mode: ``refuse``, ``warn`` or ``off``.
        clock: the clock :meth:`poll` measures the interval on (required for :meth:`poll`).
        check_interval_s: how often :meth:`poll` reads the arm.
    """

    def __init__(self, arm: ArmDriver | None, reference_q: Sequence[float], tolerance_rad: float,
                 mode: GuardMode = "refuse", *, clock: Clock | None = None,
                 check_interval_s: float = 1.0) -> None:
        if mode not in _MODES:
            raise UsageError(f"pose guard mode must be one of {', '.join(_MODES)}, got {mode!r}")
        ref = tuple(float(x) for x in reference_q)
        if mode != "off" and len(ref) != 5:
            raise UsageError(f"pose guard needs a 5-joint reference pose, got {len(ref)} values")
        if not tolerance_rad > 0:
            raise UsageError(f"pose guard tolerance must be positive, got {tolerance_rad}")
        if check_interval_s <= 0:
            raise UsageError(f"pose guard interval must be positive, got {check_interval_s}")
        self.arm = arm
        self.reference_q = ref
        self.tolerance_rad = float(tolerance_rad)
        self.mode: GuardMode = mode
        self.clock = clock
        self.interval_ns = s_to_ns(check_interval_s)
        self._next_ns: int | None = None
        self.last: GuardResult | None = None

    @classmethod
    def from_config(cls, arm: ArmDriver | None, reference_q: Sequence[float],
                    cfg: PoseGuardConfig, clock: Clock | None = None) -> PoseGuard:
        """A guard with ``cfg.runtime.pose_guard``'s mode, tolerance and interval."""
        mode: GuardMode = "off" if cfg.mode is False else cfg.mode  # type: ignore[assignment]
        return cls(arm, reference_q, cfg.tolerance_rad, mode, clock=clock,
                   check_interval_s=cfg.check_interval_s)

    def check(self, q: Sequence[float], *, calibrated: bool = True, t_ns: int | None = None,
              clock: str | None = None) -> GuardResult:
        """Compare ``q`` with the reference pose (pure apart from logging a change of state)."""
        if self.mode == "off":
            result = GuardResult(True, "off", (), None, 0.0, self.tolerance_rad,
                                 "pose guard off", t_ns, clock)
            self.last = result
            return result
        qs = tuple(float(x) for x in q)
        if len(qs) != len(self.reference_q):
            raise UsageError(f"pose guard got {len(qs)} joint angles, expected "
                             f"{len(self.reference_q)}")
        errors = tuple(a - r for a, r in zip(qs, self.reference_q))
        worst = max(range(len(errors)), key=lambda j: abs(errors[j]))
        worst_err = abs(errors[worst])
        within = worst_err <= self.tolerance_rad
        ok = within and calibrated
        if not calibrated:
            message = "arm is not calibrated: its joint angles cannot be trusted"
        elif within:
            message = (f"arm at the viewing pose (largest error {worst_err:.4f} rad on "
                       f"{joint_name(worst)}, tolerance {self.tolerance_rad} rad)")
        else:
            off = [f"{joint_name(j)} off by {errors[j]:+.4f} rad" for j in range(len(errors))
                   if abs(errors[j]) > self.tolerance_rad]
            message = (f"arm is not at the model's viewing pose: {', '.join(off)} "
                       f"(tolerance {self.tolerance_rad} rad); run 'youbotloc arm-pose go "
                       "viewing' or use the pose the model was recorded with")
        result = GuardResult(ok, self.mode, errors, worst, worst_err, self.tolerance_rad,
                             message, t_ns, clock)
        if self.last is None or self.last.ok != result.ok:
            if result.ok:
                log.info("pose guard: %s", message)
            else:
                log.warning("pose guard (%s): %s", self.mode, message)
        self.last = result
        return result

    def check_state(self, state: JointState) -> GuardResult:
        """:meth:`check` on a joint read (uses its calibrated flag and stamp)."""
        return self.check(state.position_rad, calibrated=state.calibrated, t_ns=state.t_ns,
                          clock=state.clock)

    def check_arm(self) -> GuardResult:
        """Read the arm once and check it."""
        if self.mode == "off":
            return self.check(())
        if self.arm is None:
            raise UsageError("pose guard has no arm to read")
        return self.check_state(self.arm.read())

    def poll(self) -> GuardResult | None:
        """Check if the interval has passed since the last poll (first call: now), else
        ``None``. Returns the new result when it checked."""
        if self.clock is None:
            raise UsageError("pose guard poll() needs a clock")
        now = self.clock.now_ns()
        if self._next_ns is not None and now < self._next_ns:
            return None
        self._next_ns = now + self.interval_ns
        return self.check_arm()

    def enforce(self, result: GuardResult | None = None) -> GuardResult:
        """Check the arm (or take ``result``) and raise if publishing must stop.

        Raises:
            SafetyError: mode ``refuse`` and the arm is off the pose.
        """
        result = self.check_arm() if result is None else result
        if not result.allow_publish:
            raise SafetyError(f"pose guard: {result.message}")
        return result
