"""The youBot arm on its EtherCAT bus: ``ethercat``.

A :class:`~youbotloc.drivers.jointarm.JointArm` backend that holds one
:class:`~youbotloc.drivers.axes.EthercatAxes` for the five joint controllers. Params
(``arm: {plugin: ethercat, params: ...}``): ``transport: {interface, cycle_hz, ...}``,
``slaves`` (default 5..9) and the accepted slave names (``TMCM-KR-841``, ``TMCM-1610``).

Calibrated state: pysoem offers no TMCL mailbox, so over EtherCAT a joint counts as
calibrated when it reports ``INITIALIZED`` and its encoder lies within its tick limits or at
the calibration stop (0 ticks). That is weaker than the TMCL flag: an encoder zeroes at
power-on, so an arm powered on *at* its stops reads as calibrated, while one powered on
elsewhere reads outside its range once it moves towards the stops. Calibrate with
youbot_driver first; ``calibration_check: assume`` trusts the arm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from youbotloc.drivers.axes import EthercatAxes, EthercatPlugin
from youbotloc.drivers.ethercat import ARM_SLAVE_NAMES, ControllerMode, EthercatConfig
from youbotloc.drivers.jointarm import ArmJointsConfig, JointArm, RawJoints, need_five
from youbotloc.registry import DeviceContext
from youbotloc.youbot.motors import ErrorFlags


@dataclass(frozen=True)
class EthercatArmConfig(ArmJointsConfig):
    transport: EthercatConfig = field(default_factory=EthercatConfig)
    #: EtherCAT slave positions of joints 1..5 (``youbot-manipulator.cfg``: 5..9)
    slaves: tuple[int, ...] = field(default=(5, 6, 7, 8, 9), metadata={"min": 1})
    #: accepted slave names (substring match); empty accepts any
    slave_names: tuple[str, ...] = ARM_SLAVE_NAMES
    #: ``flag_and_range``: INITIALIZED set and encoder within the tick limits; ``assume``
    calibration_check: Literal["flag_and_range", "assume"] = "flag_and_range"

    def validate(self) -> None:
        ArmJointsConfig.validate(self)
        need_five("slaves", self.slaves)


class EthercatArm(EthercatPlugin, JointArm[EthercatArmConfig]):
    """``ethercat``: the arm's five controllers on the youBot's EtherCAT bus.

    Set-points are POSITION_CONTROL values in ticks, refreshed every cycle by the master
    thread; each read takes the images of one cycle, stamped at its receive. The process data
    carries no speed limit: the trajectory from :mod:`youbotloc.arm_pose.motion` is the only
    one, so never send far targets directly.

    The base's wheel controllers (slaves 1-4) are on the same bus, so the arm takes the
    device context's :func:`~youbotloc.drivers.ethercat.shared_master` of its
    ``transport.interface`` (one pysoem master, one cycle thread for both plugins; the first
    plugin to open it sets the transport settings).
    """

    Config = EthercatArmConfig
    #: encoder ticks beyond the range (and the 0 of the calibration stop) still accepted
    range_slack_ticks: ClassVar[int] = 1000

    def __init__(self, config: EthercatArmConfig, ctx: DeviceContext) -> None:
        super().__init__(config, ctx)
        self.axes = EthercatAxes(config, ctx)

    def _open_backend(self) -> None:
        def hold(axes: EthercatAxes) -> None:
            axes.wait_first_cycle(self.first_cycle_timeout_s)
            # hold where the joints are: never let a stale output image move them
            axes.write(axes.read().ticks, ControllerMode.POSITION_CONTROL)

        self._open_axes(hold)

    def _close_backend(self) -> None:
        # one user less on the shared master; the bus stops when the base is closed too.
        # While the base keeps it running the joints hold their last set-point.
        self.axes.close()

    def _read_raw(self) -> RawJoints:
        r = self.axes.read()
        return RawJoints(r.ticks, r.rpm, r.flags, r.t_ns)

    def _send_ticks(self, ticks: Sequence[int]) -> None:
        self.axes.write(ticks, ControllerMode.POSITION_CONTROL)

    def _read_calibrated(self, raw: RawJoints | None) -> tuple[bool, ...]:
        cfg = self.config
        if cfg.calibration_check == "assume":
            return (True,) * 5
        raw = raw if raw is not None else self._read_raw()
        out = []
        for j, (ticks, flags) in enumerate(zip(raw.ticks, raw.flags)):
            lo_t, hi_t = cfg.tick_limits[j]
            # the calibration stop is encoder 0, just outside the soft range: accept it
            in_range = (min(lo_t, 0) - self.range_slack_ticks <= ticks
                        <= max(hi_t, 0) + self.range_slack_ticks)
            out.append(bool(flags & ErrorFlags.INITIALIZED) and in_range)
        return tuple(out)

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), **self.axes.describe()}
