"""A fake pysoem master that serves youBot process-data images (N slaves).

The master and slave objects are ``create_autospec`` mocks of the real ``pysoem.Master`` and
``pysoem.CdefSlave`` (so a call pysoem does not have fails), with side effects that model a
bus of youBot motor controllers: every ``send_processdata`` reads each slave's 5-byte output
image (value, controller mode), advances that motor, and writes its 32-byte input image;
``receive_processdata`` returns the working counter.

    net = FakeSoemNetwork.youbot_base()          # 4 x "TMCM-1632"
    master = EthercatMaster("eth0", pysoem_module=net.module, check_permissions=False)

Faults: ``net.wkc_drop`` (cycles still to answer with a low working counter),
``net.open_error`` (exception raised by ``open``), ``net.slave_count_override``,
per-motor ``error_flags`` and a ``motion`` hook ``(position, t_s) -> (ticks, rpm) | None``.
"""

from __future__ import annotations

import threading
import time
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any
from unittest import mock

import pysoem

from youbotloc.drivers.ethercat import (
    ControllerMode,
    SlaveInput,
    decode_output,
    encode_input,
)


@dataclass
class FakeMotor:
    """One motor controller: velocity or position control in ticks and motor rpm."""

    name: str = "TMCM-1632"
    ticks_per_rev: int = 4000
    position: float = 0.0
    velocity_rpm: float = 0.0
    current_ma: int = 0
    error_flags: int = 0
    input_len: int = 32
    output_len: int = 5
    target_position: int = 0
    target_velocity: int = 0
    mode: int = ControllerMode.MOTOR_STOP
    outputs_seen: list[tuple[int, int]] = field(default_factory=list)

    def apply(self, value: int, mode: int, dt: float) -> None:
        self.mode = mode
        if mode == ControllerMode.VELOCITY_CONTROL:
            self.target_velocity = value
            self.velocity_rpm = float(value)
        elif mode == ControllerMode.POSITION_CONTROL:
            self.target_position = value
            self.velocity_rpm = 0.0
            self.position = float(value)
        elif mode == ControllerMode.MOTOR_STOP:
            self.velocity_rpm = 0.0
        self.position += self.velocity_rpm / 60.0 * self.ticks_per_rev * dt

    def image(self, ticks: int, rpm: int) -> bytes:
        if self.input_len != 32:
            return bytes(self.input_len)
        wrapped = (ticks + (1 << 31)) % (1 << 32) - (1 << 31)
        return encode_input(SlaveInput(wrapped, self.current_ma, rpm, self.error_flags,
                                       self.target_position, 0, self.target_velocity, rpm))


class FakeSoemNetwork:
    """A bus of :class:`FakeMotor` slaves behind an autospec'd ``pysoem.Master``.

    Args:
        motors: the slaves in bus order (position 1 first).
        time_fn: seconds now, for the motor models.
        motion: optional hook ``(position, t_s) -> (ticks, rpm)`` overriding a motor's model.
    """

    def __init__(self, motors: Sequence[FakeMotor], *, time_fn: Callable[[], float] | None = None,
                 motion: Callable[[int, float], tuple[float, float] | None] | None = None) -> None:
        self.motors = list(motors)
        self.time_fn = time_fn or time.monotonic
        self.motion = motion
        self.wkc_drop = 0
        self.wkc_drop_forever = False
        self.open_error: BaseException | None = None
        self.slave_count_override: int | None = None
        self.reach_op = True
        self.cycles = 0
        self.masters: list[Any] = []
        self._lock = threading.Lock()
        self._t_last = self.time_fn()
        self.module = types.SimpleNamespace(
            Master=self._make_master, SAFEOP_STATE=pysoem.SAFEOP_STATE,
            OP_STATE=pysoem.OP_STATE, INIT_STATE=pysoem.INIT_STATE,
            PREOP_STATE=pysoem.PREOP_STATE, NONE_STATE=pysoem.NONE_STATE)

    @classmethod
    def youbot_base(cls, name: str = "TMCM-1632", **kw: Any) -> FakeSoemNetwork:
        """Four base wheel controllers LF, RF, LB, RB at positions 1..4."""
        return cls([FakeMotor(name=name) for _ in range(4)], **kw)

    @property
    def expected_wkc(self) -> int:
        return 3 * len(self.motors)

    def _make_master(self) -> Any:
        master = mock.create_autospec(pysoem.Master, instance=True)
        slaves = []
        for motor in self.motors:
            s = mock.create_autospec(pysoem.CdefSlave, instance=True)
            s.name = motor.name
            s.input = bytes(motor.input_len)
            s.output = bytes(motor.output_len)
            s.state = pysoem.INIT_STATE
            s.al_status = 0
            slaves.append(s)
        master.slaves = slaves
        master.expected_wkc = self.expected_wkc
        master.state = pysoem.INIT_STATE

        def open_(ifname: str, *a: Any) -> None:
            if self.open_error is not None:
                raise self.open_error

        def config_init(*a: Any) -> int:
            n = len(self.motors) if self.slave_count_override is None \
                else self.slave_count_override
            master.slaves = slaves[:n]
            return n

        def state_check(state: int, timeout: int = 50000) -> int:
            if state == pysoem.OP_STATE and not self.reach_op:
                return pysoem.SAFEOP_STATE
            for s in master.slaves:
                s.state = state
            return state

        master.open.side_effect = open_
        master.config_init.side_effect = config_init
        master.config_map.return_value = 0
        master.state_check.side_effect = state_check
        master.send_processdata.side_effect = lambda *a: self._cycle(master.slaves)
        master.receive_processdata.side_effect = lambda *a: self._wkc()
        master.read_state.return_value = pysoem.SAFEOP_STATE
        self.masters.append(master)
        return master

    def _wkc(self) -> int:
        with self._lock:
            if self.wkc_drop_forever:
                return 0
            if self.wkc_drop:
                self.wkc_drop -= 1
                return self.expected_wkc - 3
            return self.expected_wkc

    def _cycle(self, slaves: Sequence[Any]) -> int:
        with self._lock:
            t = self.time_fn()
            dt = max(0.0, t - self._t_last)
            self._t_last = t
            self.cycles += 1
            for pos, (s, motor) in enumerate(zip(slaves, self.motors), start=1):
                out = decode_output(bytes(s.output)) if motor.output_len == 5 else None
                if out is not None:
                    motor.outputs_seen.append((out.value, out.mode))
                    del motor.outputs_seen[:-50]
                    motor.apply(out.value, out.mode, dt)
                ticks, rpm = int(motor.position), int(round(motor.velocity_rpm))
                if self.motion is not None:
                    got = self.motion(pos, t)
                    if got is not None:
                        ticks, rpm = int(got[0]), int(round(got[1]))
                s.input = motor.image(ticks, rpm)
            return 0
