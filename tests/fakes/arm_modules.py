"""Fake youBot arms for tests.

* :class:`FakeArm` is a joint-level :class:`~youbotloc.interfaces.ArmDriver` (the interface
  ``arm-pose`` and the pose guard talk to): five joints that move toward the last commanded
  position at a limited speed on an injected clock, with knobs for a stalled joint, motor error
  flags appearing mid-move, an uncalibrated arm and a hook run on every command (e.g. to raise
  ``KeyboardInterrupt``). It records every command, so a test can prove that nothing was sent.
  It is registered in tests as the ``fake`` arm plugin (``Config`` + ``(config, ctx)``).
* :func:`youbot_arm_modules` builds on :mod:`tests.fakes.tmcl_module`: five TMCL arm joints as
  separate modules (or one 5-axis module), with the calibrated flag in global parameter
  bank 2 index 16, per-axis error/status flags, and stalled axes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from tests.fakes.tmcl_module import AxisState, FakeTmclBus, FakeTmclModule
from youbotloc.clock import Clock, MonotonicClock
from youbotloc.config.arm import DEFAULT_POSES
from youbotloc.drivers.tmcl import Command
from youbotloc.interfaces import ArmDriver
from youbotloc.registry import DeviceContext
from youbotloc.types import JointState
from youbotloc.youbot.limits import GEAR_RATIOS, INVERTED
from youbotloc.youbot.motors import rad_to_ticks


class FakeArm(ArmDriver):
    """Five joints moving toward their command at ``speed_rad_s`` (see the module docstring)."""

    @dataclass(frozen=True)
    class Config:
        start: tuple[float, ...] = DEFAULT_POSES["rest"]
        speed_rad_s: float = 1.0
        calibrated: bool = True
        stall_joint: int = -1  # this joint never moves
        flags_after_commands: int = -1  # set error_flags once this many commands were sent
        flags: tuple[int, ...] = (0, 0, 0, 0, 0)

    #: every instance made, newest last (the CLI makes its own; tests look here)
    instances: ClassVar[list[FakeArm]] = []

    def __init__(self, config: FakeArm.Config | None = None, ctx: DeviceContext | None = None, *,
                 clock: Clock | None = None) -> None:
        self.config = config or FakeArm.Config()
        self.clock = clock or (ctx.clock if ctx is not None else MonotonicClock())
        self.q = [float(x) for x in self.config.start]
        self.target = list(self.q)
        self.velocity = [0.0] * 5
        self.calibrated = self.config.calibrated
        self.error_flags = [0] * 5
        stall = self.config.stall_joint
        self.stalled: set[int] = {stall} if stall >= 0 else set()
        self.commands: list[tuple[float, ...]] = []
        self.stops = 0
        self.opened = self.closed = 0
        self.on_command: Callable[[int], None] | None = None
        self._t = self.clock.now_ns()
        FakeArm.instances.append(self)

    def open(self) -> None:
        self.opened += 1

    def close(self) -> None:
        self.closed += 1

    def _advance(self) -> None:
        now = self.clock.now_ns()
        dt = max(0, now - self._t) / 1e9
        self._t = now
        step = self.config.speed_rad_s * dt
        for j in range(5):
            if j in self.stalled:
                self.velocity[j] = 0.0
                continue
            d = self.target[j] - self.q[j]
            move = max(-step, min(step, d))
            self.q[j] += move
            self.velocity[j] = move / dt if dt > 0 else 0.0

    def read(self) -> JointState:
        self._advance()
        return JointState(self.clock.now_ns(), self.clock.name, tuple(self.q),
                          tuple(self.velocity), tuple(self.error_flags), self.calibrated)

    def command_positions(self, q: Sequence[float]) -> None:
        self._advance()
        self.commands.append(tuple(float(x) for x in q))
        self.target = [float(x) for x in q]
        n = self.config.flags_after_commands
        if n >= 0 and len(self.commands) >= n:
            self.error_flags = list(self.config.flags)
        if self.on_command is not None:
            self.on_command(len(self.commands))

    def stop(self) -> None:
        self._advance()
        self.stops += 1
        self.target = list(self.q)


# --------------------------------------------------------------------------------------------
# TMCL-level arm modules

#: calibrated flag: global parameter bank 2 index 16 (reference §2.4)
CALIBRATED_BANK, CALIBRATED_INDEX = 2, 16
#: the axis parameter the arm driver reads error/status flags from (its default)
STATUS_PARAM = 156


class StallableModule(FakeTmclModule):
    """A TMCL module whose listed motors do not move (blocked joint)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stalled: set[int] = set()

    def _advance(self) -> None:
        frozen = {m: (self.axes[m].position, self.axes[m].target) for m in self.stalled}
        super()._advance()
        for m, (pos, _target) in frozen.items():
            self.axes[m].position = pos
            self.axes[m].velocity_rpm = 0.0


@dataclass
class ArmModuleSet:
    """The fake modules for one arm and where each joint lives."""

    bus: FakeTmclBus
    joints: list[tuple[int, int]] = field(default_factory=list)  # (address, motor) per joint

    def module(self, joint: int) -> FakeTmclModule:
        return self.bus[self.joints[joint][0]]

    def axis(self, joint: int) -> AxisState:
        address, motor = self.joints[joint]
        return self.bus[address].axes[motor]

    def set_calibrated(self, value: bool) -> None:
        for address in {a for a, _ in self.joints}:
            self.bus[address].globals[(CALIBRATED_BANK, CALIBRATED_INDEX)] = int(value)

    def set_flags(self, joint: int, flags: int) -> None:
        self.axis(joint).params[STATUS_PARAM] = flags

    def stall(self, joint: int) -> None:
        address, motor = self.joints[joint]
        module = self.bus[address]
        assert isinstance(module, StallableModule), module
        module.stalled.add(motor)

    def joint_ticks(self, joint: int) -> int:
        return int(math.floor(self.axis(joint).position))

    def mvp_count(self) -> int:
        return sum(1 for a in {a for a, _ in self.joints}
                   for r in self.bus[a].requests if r.command == Command.MVP)


def youbot_arm_modules(start: Sequence[float] = DEFAULT_POSES["rest"], *,
                       time_fn: Callable[[], float] | None = None,
                       layout: str = "modules", first_address: int = 1,
                       calibrated: bool = True) -> ArmModuleSet:
    """Fake TMCL modules for the five arm joints at ``start`` (driver angles).

    Args:
        start: the initial joint angles (rad), converted to ticks with the reference's gear
            ratios and inversion.
        time_fn: seconds now (use the test's virtual clock).
        layout: ``"modules"``: five single-axis modules at addresses ``first_address..+4``;
            ``"axes"``: one 5-axis module at ``first_address``, joints as motors 0..4.
        calibrated: the modules' calibrated flag.
    """
    ticks = [rad_to_ticks(q, g, inv) for q, g, inv in zip(start, GEAR_RATIOS, INVERTED)]
    if layout == "modules":
        mods: list[StallableModule] = []
        for j in range(5):
            m = StallableModule(first_address + j, 1, time_fn=time_fn, initial_ticks=ticks[j],
                    firmware="1610V148")
            mods.append(m)
        joints = [(first_address + j, 0) for j in range(5)]
    elif layout == "axes":
        m = StallableModule(first_address, 5, time_fn=time_fn, firmware="1610V148")
        for j in range(5):
            m.axes[j].position = float(ticks[j])
            m.axes[j].target = float(ticks[j])
        mods = [m]
        joints = [(first_address, j) for j in range(5)]
    else:
        raise ValueError(f"unknown layout {layout!r}")
    for m in mods:
        for ax in m.axes:
            ax.mode = "position"
            ax.target = ax.position
    out = ArmModuleSet(FakeTmclBus(mods), joints)
    out.set_calibrated(calibrated)
    return out
