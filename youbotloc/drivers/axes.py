"""Axis groups: the motor controllers one driver holds, one class per bus.

LeRobot composes one motor bus into each robot (``lerobot/motors/motors_bus.py``); here each
hardware driver holds one axis group, and the bus's own work (which controller is which axis,
reading positions, velocities and error flags, sending set-points) is written once, for the
base's four wheels and the arm's five joints alike:

* :class:`TmclAxes`: axes on Trinamic modules, one ``(module, motor)`` each, spoken to with
  TMCL over the transport that the params' ``transport:`` block makes on open
  (:class:`~youbotloc.drivers.transport.TmclTransportConfig`);
* :class:`EthercatAxes`: the controllers at the params' slave positions, on the device
  context's one EtherCAT master of that interface
  (:func:`~youbotloc.drivers.ethercat.shared_master`), shared by the base and the arm.

A read of either is an :class:`AxisRead`: int32 encoder ticks, motor rpm and error flags, one
per axis in the group's order, and the time of the position read. Units, limits and safety
are the drivers' (:mod:`~youbotloc.drivers.wheelbase`, :mod:`~youbotloc.drivers.jointarm`).
:class:`TmclSerialPlugin`, :class:`TmclCanPlugin` and :class:`EthercatPlugin` are what the
base and arm plugin classes on one link declare alike: the link's doctor checks, the group's
``transport`` or ``master``, and for EtherCAT the capability and the pysoem test hook.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from youbotloc.clock import Clock
from youbotloc.config import Config as Setup
from youbotloc.config import PluginSpec
from youbotloc.doctor import Check
from youbotloc.drivers import doctor as links
from youbotloc.drivers.ethercat import (
    ControllerMode,
    EthercatConfig,
    EthercatMaster,
    SlaveOutput,
    pysoem_missing,
    shared_master,
)
from youbotloc.drivers.tmcl import AxisParam, Command, MvpType
from youbotloc.drivers.transport import TmclTransport, TmclTransportConfig
from youbotloc.errors import DeviceIOError, DeviceStatusError
from youbotloc.registry import DeviceContext


@dataclass(frozen=True)
class AxisRead:
    """One read of an axis group: encoder ticks, motor rpm and error flags per axis, and
    ``t_ns``, the time of the position read on the group's clock (TMCL: the midpoint of the
    position round trips; EtherCAT: the cycle's receive)."""

    ticks: tuple[int, ...]
    rpm: tuple[int, ...]
    flags: tuple[int, ...]
    t_ns: int


# --------------------------------------------------------------------------------------------
# TMCL


class TmclAxesParams(Protocol):
    """The params a :class:`TmclAxes` reads (the TMCL base and arm configs have them)."""

    @property
    def modules(self) -> Sequence[int]: ...
    @property
    def motors(self) -> Sequence[int]: ...
    @property
    def error_flags_param(self) -> int | None: ...
    @property
    def transport(self) -> TmclTransportConfig: ...


class TmclAxes:
    """Axes ``zip(params.modules, params.motors)`` on Trinamic modules, over one transport.

    The transport is made from ``params.transport`` on every :meth:`open`. A read is GAP 1
    (actual position) for every axis, stamped at the midpoint of those round trips on
    ``clock``, then GAP 3 (actual velocity) unless left out, then the error flags parameter
    when ``params.error_flags_param`` names one (the flags stay 0 otherwise).

    Raises (from every request): the transport's errors,
    :class:`~youbotloc.errors.DeviceTimeoutError`, ``ProtocolError``, ``DeviceStatusError``
    and :class:`~youbotloc.errors.DeviceIOError` (also when the group is not open).
    """

    def __init__(self, params: TmclAxesParams, clock: Clock) -> None:
        if len(params.modules) != len(params.motors):
            raise ValueError(f"{len(params.modules)} modules but {len(params.motors)} motors")
        self.params = params
        self.clock = clock
        self.axes: tuple[tuple[int, int], ...] = tuple(zip(params.modules, params.motors))
        self._transport: TmclTransport | None = None

    @property
    def transport(self) -> TmclTransport:
        """The transport the last :meth:`open` made (kept after close for its statistics)."""
        if self._transport is None:
            raise DeviceIOError("the TMCL axes are not open")
        return self._transport

    def open(self, prime: Callable[[TmclAxes], None] | None = None) -> None:
        """Make and open the transport, ask every axis for its position (a module that does
        not answer fails here), then ``prime(self)``; on any failure the transport is closed
        again and the error raised."""
        transport = self.params.transport.make()
        transport.open()
        self._transport = transport
        try:
            self.get(AxisParam.ACTUAL_POSITION)
            if prime is not None:
                prime(self)
        except Exception:
            transport.close()
            raise

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def get(self, param: int) -> tuple[int, ...]:
        """GAP ``param`` of every axis."""
        request = self.transport.request
        return tuple(request(m, Command.GAP, param, mot) for m, mot in self.axes)

    def set(self, param: int, values: Sequence[int]) -> None:
        """SAP ``param`` of each axis to its value."""
        for (m, mot), v in zip(self.axes, values):
            self.transport.request(m, Command.SAP, param, mot, int(v))

    def read(self, *, velocity: bool = True) -> AxisRead:
        """Positions, velocities (zeros when ``velocity`` is false) and flags of every axis."""
        zeros = (0,) * len(self.axes)
        t0 = self.clock.now_ns()
        ticks = self.get(AxisParam.ACTUAL_POSITION)
        t1 = self.clock.now_ns()
        rpm = self.get(AxisParam.ACTUAL_VELOCITY) if velocity else zeros
        fp = self.params.error_flags_param
        flags = tuple(f & 0xFFFFFFFF for f in self.get(fp)) if fp is not None else zeros
        return AxisRead(ticks, rpm, flags, (t0 + t1) // 2)

    def rotate(self, rpm: Sequence[int]) -> None:
        """Turn each axis at its motor rpm: ROR with the speed, ROL for a negative one
        (firmwares differ on signed ROR values)."""
        for (m, mot), v in zip(self.axes, rpm):
            cmd = Command.ROR if v >= 0 else Command.ROL
            self.transport.request(m, cmd, 0, mot, abs(int(v)))

    def stop(self) -> None:
        """MST on every axis."""
        for m, mot in self.axes:
            self.transport.request(m, Command.MST, 0, mot, 0)

    def move_to(self, ticks: Sequence[int]) -> None:
        """MVP ABS: each axis to its set-point in encoder ticks."""
        for (m, mot), t in zip(self.axes, ticks):
            self.transport.request(m, Command.MVP, MvpType.ABS, mot, int(t))

    def global_param(self, index: int, bank: int) -> tuple[int, ...]:
        """GGP ``index`` of ``bank`` on each axis's module (asked once per module)."""
        values: dict[int, int] = {}
        for m, _mot in self.axes:
            if m not in values:
                values[m] = self.transport.request(m, Command.GGP, index, bank)
        return tuple(values[m] for m, _mot in self.axes)

    def describe(self) -> dict[str, Any]:
        """The transport's facts and statistics (nothing before the first open)."""
        return self._transport.describe() if self._transport is not None else {}


class TmclPlugin:
    """What the TMCL base and arm plugin classes share; each holds its :class:`TmclAxes` as
    ``axes``."""

    axes: TmclAxes

    @property
    def transport(self) -> TmclTransport:
        """The axis group's transport (made on open)."""
        return self.axes.transport


class TmclSerialPlugin(TmclPlugin):
    """A TMCL plugin on a serial line: its link's doctor checks."""

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return links.serial_link_checks(kind, spec, cfg)


class TmclCanPlugin(TmclPlugin):
    """A TMCL plugin on a CAN bus: its link's doctor checks."""

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return links.can_link_checks(kind, spec, cfg)


# --------------------------------------------------------------------------------------------
# EtherCAT


class EthercatAxesParams(Protocol):
    """The params an :class:`EthercatAxes` reads (the EtherCAT base and arm configs)."""

    @property
    def transport(self) -> EthercatConfig: ...
    @property
    def slaves(self) -> Sequence[int]: ...
    @property
    def slave_names(self) -> Sequence[str]: ...


class EthercatAxes:
    """The controllers at ``params.slaves`` on the device context's shared EtherCAT master.

    The youBot's base and arm sit on one bus: each group opens the one master of its
    interface once more and releases it on close; the bus stops when its last user leaves.
    A read takes the input images of one cycle, stamped at that cycle's receive; written
    set-points are sent every cycle by the master's thread until replaced.
    """

    def __init__(self, params: EthercatAxesParams, ctx: DeviceContext) -> None:
        self.params = params
        self.ctx = ctx
        #: the shared master while this group is open
        self.master: EthercatMaster | None = None

    def _master(self) -> EthercatMaster:
        if self.master is None:
            raise DeviceIOError("the EtherCAT axes are not open")
        return self.master

    def open(self, prime: Callable[[EthercatAxes], None] | None = None, *,
             pysoem_module: Any = None, check_permissions: bool = True) -> None:
        """Open the shared master, check the slaves at ``params.slaves`` against
        ``params.slave_names`` and ``prime(self)`` (write the first set-points, wait for a
        cycle). Should any step fail, this group's use of the master is closed again."""
        p = self.params
        master = shared_master(self.ctx, p.transport, pysoem_module=pysoem_module,
                               check_permissions=check_permissions)
        master.open()
        self.master = master
        try:
            master.find_slaves(p.slaves, p.slave_names)
            if prime is not None:
                prime(self)
        except Exception:
            self.close()
            raise

    def close(self) -> None:
        """One user less on the shared master."""
        master, self.master = self.master, None
        if master is not None:
            master.close()

    def read(self) -> AxisRead:
        t, images = self._master().read_inputs(self.params.slaves)
        return AxisRead(tuple(i.actual_position for i in images),
                        tuple(i.actual_velocity for i in images),
                        tuple(i.error_flags for i in images), t)

    def write(self, values: Sequence[int], mode: ControllerMode) -> None:
        """Each slave's set-point (ticks, rpm, ... as ``mode`` says) from the next cycle on."""
        master = self._master()
        for pos, v in zip(self.params.slaves, values):
            master.write_output(pos, SlaveOutput(int(v), mode))

    def wait_cycle(self, timeout_s: float) -> bool:
        return self._master().wait_cycle(timeout_s)

    def wait_first_cycle(self, timeout_s: float) -> None:
        """Wait for a good cycle; :class:`DeviceStatusError` if none comes within ``timeout_s``."""
        if not self.wait_cycle(timeout_s):
            raise DeviceStatusError(f"no good EtherCAT cycle on {self._master().interface} "
                                    f"within {timeout_s} s")

    def describe(self) -> dict[str, Any]:
        """The master's facts while open."""
        return self.master.describe() if self.master is not None else {}


class EthercatPlugin:
    """What the EtherCAT base and arm plugin classes declare alike; each holds its
    :class:`EthercatAxes` as ``axes``."""

    capabilities: ClassVar[tuple[str, ...]] = ("CAP_NET_RAW",)
    #: injectable for tests (the fake pysoem master); None imports pysoem
    pysoem_module: ClassVar[Any] = None
    check_permissions: ClassVar[bool] = True
    #: seconds to wait for the first good cycle after open
    first_cycle_timeout_s: ClassVar[float] = 2.0
    axes: EthercatAxes

    @classmethod
    def check_available(cls) -> str | None:
        return pysoem_missing(cls.pysoem_module)

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Setup) -> list[Check]:
        return links.ethercat_link_checks(kind, spec, cfg)

    @property
    def master(self) -> EthercatMaster | None:
        """The shared master while the plugin is open."""
        return self.axes.master

    def _open_axes(self, prime: Callable[[EthercatAxes], None]) -> None:
        self.axes.open(prime, pysoem_module=self.pysoem_module,
                       check_permissions=self.check_permissions)
