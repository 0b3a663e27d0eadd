"""The youBot base on its own EtherCAT bus: ``ethercat``.

A :class:`~youbotloc.drivers.wheelbase.WheelBase` backend that holds one
:class:`~youbotloc.drivers.axes.EthercatAxes` for the four wheel controllers. Params
(``base: {plugin: ethercat, params: ...}``): ``transport: {interface, cycle_hz, ...}``,
``slaves`` (positions of LF, RF, LB, RB, default 1..4) and the accepted slave names.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from youbotloc.drivers.axes import EthercatAxes, EthercatPlugin
from youbotloc.drivers.ethercat import BASE_SLAVE_NAMES, ControllerMode, EthercatConfig
from youbotloc.drivers.wheelbase import Quad, RawWheels, WheelBase, WheelBaseConfig, quad
from youbotloc.registry import DeviceContext

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EthercatBaseConfig(WheelBaseConfig):
    transport: EthercatConfig = field(default_factory=EthercatConfig)
    #: EtherCAT slave positions of LF, RF, LB, RB (``youbot-base.cfg`` JointTopology)
    slaves: tuple[int, int, int, int] = field(default=(1, 2, 3, 4), metadata={"min": 1})
    #: accepted slave names (substring match); empty accepts any
    slave_names: tuple[str, ...] = BASE_SLAVE_NAMES


class EthercatBase(EthercatPlugin, WheelBase[EthercatBaseConfig]):
    """``ethercat``: the base's four controllers on the youBot's EtherCAT bus.

    Velocity commands are VELOCITY_CONTROL set-points in motor rpm, refreshed every cycle by
    the master thread; stop is a zero-velocity set-point. Each read takes the images of one
    cycle, stamped at that cycle's receive.
    """

    Config = EthercatBaseConfig

    def __init__(self, config: EthercatBaseConfig, ctx: DeviceContext) -> None:
        super().__init__(config, ctx)
        self.axes = EthercatAxes(config, ctx)

    def _open_backend(self) -> None:
        def stand_still(axes: EthercatAxes) -> None:
            axes.write((0, 0, 0, 0), ControllerMode.VELOCITY_CONTROL)
            axes.wait_first_cycle(self.first_cycle_timeout_s)
            axes.read()

        self._open_axes(stand_still)

    def _close_backend(self) -> None:
        if self.axes.master is None:
            return
        try:  # leave the wheels at zero velocity: send it for a few cycles before closing
            self.axes.write((0, 0, 0, 0), ControllerMode.VELOCITY_CONTROL)
            for _ in range(3):
                self.axes.wait_cycle(0.1)
        except Exception as err:
            log.warning("could not send the final stop over EtherCAT: %s", err)
        finally:
            self.axes.close()

    def _read_raw(self) -> RawWheels:
        r = self.axes.read()
        return RawWheels(quad(r.ticks), quad(r.rpm), quad(r.flags), r.t_ns)

    def _send_rpm(self, rpm: Quad) -> None:
        self.axes.write(rpm, ControllerMode.VELOCITY_CONTROL)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), **self.axes.describe()}
