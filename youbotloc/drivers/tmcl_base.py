"""The youBot base on Trinamic modules over TMCL: ``tmcl_serial`` and ``tmcl_can``.

A :class:`~youbotloc.drivers.wheelbase.WheelBase` backend that holds one
:class:`~youbotloc.drivers.axes.TmclAxes` for the four wheels (LF, RF, LB, RB). Plugins
(``base: {plugin: NAME, params: ...}``):

* ``tmcl_serial`` (:class:`TmclSerialBase`): ``transport: {port, baudrate, ...}``,
  ``modules`` / ``motors`` per wheel;
* ``tmcl_can`` (:class:`TmclCanBase`): ``transport: {interface, channel, host_id, ...}``.

A read is GAP 1 (actual position) for the four wheels, stamped at the midpoint of those
four round trips, then GAP 3 (actual velocity) and, if configured, the flags parameter.
Velocity commands are ROR (ROL when negative) with the motor rpm; stop is MST.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from youbotloc.drivers.axes import TmclAxes, TmclAxesParams, TmclCanPlugin, TmclSerialPlugin
from youbotloc.drivers.transport import CanTransportConfig, SerialTransportConfig
from youbotloc.drivers.wheelbase import (
    Quad,
    RawWheels,
    WheelBase,
    WheelBaseConfig,
    WheelParams,
    quad,
)
from youbotloc.registry import DeviceContext


@dataclass(frozen=True)
class _TmclWheels:
    #: module address of each wheel, LF RF LB RB (one single-axis module per wheel)
    modules: tuple[int, int, int, int] = (1, 2, 3, 4)
    #: motor number of each wheel on its module (0..3 for one 4-axis module)
    motors: tuple[int, int, int, int] = (0, 0, 0, 0)
    #: axis parameter holding the status/error flags (None: not read, flags stay 0)
    error_flags_param: int | None = field(default=None, metadata={"min": 0, "max": 255})


@dataclass(frozen=True)
class TmclSerialBaseConfig(WheelBaseConfig, _TmclWheels):
    transport: SerialTransportConfig = field(default_factory=SerialTransportConfig)


@dataclass(frozen=True)
class TmclCanBaseConfig(WheelBaseConfig, _TmclWheels):
    transport: CanTransportConfig = field(default_factory=CanTransportConfig)


class TmclWheelParams(WheelParams, TmclAxesParams, Protocol):
    """The params of a TMCL base: :class:`WheelParams` and those of its axis group."""


TC = TypeVar("TC", bound=TmclWheelParams)


class TmclBase(WheelBase[TC]):
    """Wheels on Trinamic modules spoken to with TMCL (see the module docstring); the
    transport comes from the config's ``transport`` block."""

    def __init__(self, config: TC, ctx: DeviceContext) -> None:
        super().__init__(config, ctx)
        self.axes = TmclAxes(config, self.clock)

    def _open_backend(self) -> None:
        self.axes.open()

    def _close_backend(self) -> None:
        self.axes.close()

    def _read_raw(self) -> RawWheels:
        r = self.axes.read()
        return RawWheels(quad(r.ticks), quad(r.rpm), quad(r.flags), r.t_ns)

    def _send_rpm(self, rpm: Quad) -> None:
        self.axes.rotate(rpm)

    def _stop_backend(self) -> None:
        self.axes.stop()

    def describe(self) -> dict[str, Any]:
        """The driver's own facts and ``stats``, and its bus's under ``link`` (the transport,
        its port or channel and its own ``stats``: requests, timeouts, retries...)."""
        return {**super().describe(), "link": self.axes.describe()}


class TmclSerialBase(TmclSerialPlugin, TmclBase[TmclSerialBaseConfig]):
    """``tmcl_serial``: the base over RS-485/USB (pyserial)."""

    Config = TmclSerialBaseConfig


class TmclCanBase(TmclCanPlugin, TmclBase[TmclCanBaseConfig]):
    """``tmcl_can``: the base over CAN (python-can, any interface)."""

    Config = TmclCanBaseConfig
