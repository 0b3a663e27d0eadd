"""The youBot arm on Trinamic modules over TMCL: ``tmcl_serial`` and ``tmcl_can``.

A :class:`~youbotloc.drivers.jointarm.JointArm` backend that holds one
:class:`~youbotloc.drivers.axes.TmclAxes` for the five joints. Plugins
(``arm: {plugin: NAME, params: ...}``):

* ``tmcl_serial`` (:class:`TmclSerialArm`): ``transport: {port, baudrate, ...}``;
  ``modules`` / ``motors`` per joint (default five single-axis modules at addresses 1..5,
  motor 0; for one 5-axis module use ``modules: [1, 1, 1, 1, 1]``, ``motors: [0, 1, 2, 3, 4]``);
* ``tmcl_can`` (:class:`TmclCanArm`): ``transport: {interface, channel, host_id, module_ids}``.

Calibrated state: global parameter bank 2 index 16 on each joint's module (youbot_driver's
flag, set after the end-stop calibration); ``check_calibration: false`` trusts the arm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from youbotloc.drivers.axes import TmclAxes, TmclAxesParams, TmclCanPlugin, TmclSerialPlugin
from youbotloc.drivers.jointarm import ArmJointsConfig, ArmParams, JointArm, RawJoints, need_five
from youbotloc.drivers.tmcl import CALIBRATED_FLAG_INDEX, USER_VARIABLE_BANK, AxisParam
from youbotloc.drivers.transport import CanTransportConfig, SerialTransportConfig
from youbotloc.registry import DeviceContext


@dataclass(frozen=True)
class _TmclJoints:
    #: module address of each joint (default: five single-axis modules 1..5)
    modules: tuple[int, ...] = (1, 2, 3, 4, 5)
    #: motor number of each joint on its module (0..4 for one 5-axis module)
    motors: tuple[int, ...] = (0, 0, 0, 0, 0)
    #: axis parameter with the status/error flags (None: not read, flags stay 0). The reference
    #: does not confirm the number for the youBot's modules: check your module's manual.
    error_flags_param: int | None = field(default=None, metadata={"min": 0, "max": 255})
    #: read the actual velocity too (one more request per joint per read)
    read_velocity: bool = True
    #: check the calibrated flag (GGP bank 2 index 16); false trusts the arm
    check_calibration: bool = True


@dataclass(frozen=True)
class TmclArmJointsConfig(ArmJointsConfig, _TmclJoints):
    """The params of every TMCL arm; the subclass adds its ``transport`` block."""

    def validate(self) -> None:
        ArmJointsConfig.validate(self)
        need_five("modules", self.modules)
        need_five("motors", self.motors)


@dataclass(frozen=True)
class TmclSerialArmConfig(TmclArmJointsConfig):
    transport: SerialTransportConfig = field(default_factory=SerialTransportConfig)


@dataclass(frozen=True)
class TmclCanArmConfig(TmclArmJointsConfig):
    transport: CanTransportConfig = field(default_factory=CanTransportConfig)


class TmclJointParams(ArmParams, TmclAxesParams, Protocol):
    """The params of a TMCL arm: :class:`ArmParams`, those of its axis group and:"""

    @property
    def read_velocity(self) -> bool: ...
    @property
    def check_calibration(self) -> bool: ...


TC = TypeVar("TC", bound=TmclJointParams)


class TmclArm(JointArm[TC]):
    """Joints on Trinamic modules spoken to with TMCL; the transport comes from the config.

    A read is GAP 1 (actual position) for the five joints, stamped at the midpoint of those
    round trips, then GAP 3 (actual velocity) and the flags parameter when configured.
    Set-points are MVP ABS in ticks; on open the max positioning velocity (SAP 4) is set to
    the firmware speed cap. Stop sends MVP ABS to the positions just read (hold).
    """

    def __init__(self, config: TC, ctx: DeviceContext) -> None:
        super().__init__(config, ctx)
        self.axes = TmclAxes(config, self.clock)

    def _open_backend(self) -> None:
        speed = self.firmware_speed_rad_s()

        def cap_speed(axes: TmclAxes) -> None:
            axes.set(AxisParam.MAX_POSITIONING_VELOCITY,
                     [self.rad_s_to_rpm(j, speed) for j in range(len(axes.axes))])

        self.axes.open(cap_speed)

    def _close_backend(self) -> None:
        self.axes.close()

    def _read_raw(self) -> RawJoints:
        r = self.axes.read(velocity=self.config.read_velocity)
        return RawJoints(r.ticks, r.rpm, r.flags, r.t_ns)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        self.axes.move_to(ticks)

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        if not self.config.check_calibration:
            return (True,) * 5
        flags = self.axes.global_param(CALIBRATED_FLAG_INDEX, USER_VARIABLE_BANK)
        return tuple(v == 1 for v in flags)

    def describe(self) -> dict[str, Any]:
        """The driver's own facts and ``stats``, and its bus's under ``link`` (the transport,
        its port or channel and its own ``stats``: requests, timeouts, retries...)."""
        return {**super().describe(), "link": self.axes.describe()}


class TmclSerialArm(TmclSerialPlugin, TmclArm[TmclSerialArmConfig]):
    """``tmcl_serial``: the arm over RS-485/USB (pyserial)."""

    Config = TmclSerialArmConfig


class TmclCanArm(TmclCanPlugin, TmclArm[TmclCanArmConfig]):
    """``tmcl_can``: the arm over CAN (python-can, any interface)."""

    Config = TmclCanArmConfig
