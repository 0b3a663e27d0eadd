"""youBot EtherCAT: process-data images (pure codec) and a pysoem master with its own cycle.

Process data per motor controller slave (reference §2.2, ``YouBotSlaveMsg.hpp``, packed,
little-endian)::

    output (master -> slave, 5 bytes)   '<iB'        value, controllerMode
    input  (slave -> master, 32 bytes)  '<iiiIiiii'  actualPosition [ticks], actualCurrent [mA],
        actualVelocity [motor rpm], errorFlags, targetPosition, targetCurrent, targetVelocity,
        rampGeneratorVelocity

:class:`EthercatMaster` opens a network interface with pysoem (needs ``CAP_NET_RAW``), finds
the slaves, brings them to OP and runs the cyclic exchange in its own thread (default 1 kHz,
youbot_driver's rate), checking the working counter every cycle. Drivers use::

    with EthercatMaster("eth0", cycle_hz=1000) as m:
        m.find_slaves([1, 2, 3, 4], names=("TMCM-1632", "TMCM-174"))
        m.write_output(1, SlaveOutput(300, ControllerMode.VELOCITY_CONTROL))
        inp = m.read_input(1)          # SlaveInput of the newest cycle
        t_ns = m.input_t_ns            # host clock time of that cycle's receive

Base and arm share one bus: plugins get the master with ``shared_master(ctx, config)``
(one per interface per device context, reference-counted ``open``/``close``).
Slave positions are 1-based as in SOEM and ``youbot-base.cfg`` (``BaseLeftFront = 1``).
TMCL over the EtherCAT mailbox (§2.4) is not used: pysoem offers no raw mailbox write.
"""

from __future__ import annotations

import enum
import logging
import os
import struct
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from youbotloc.clock import Clock, MonotonicClock, s_to_ns
from youbotloc.errors import (
    DeviceIOError,
    PermissionDeniedError,
    PluginError,
    ProtocolError,
)
from youbotloc.registry import DeviceContext
from youbotloc.youbot.motors import KNOWN_MASK, ErrorFlags, fault_names

log = logging.getLogger(__name__)

OUTPUT_STRUCT = struct.Struct("<iB")
INPUT_STRUCT = struct.Struct("<iiiIiiii")
OUTPUT_LEN = OUTPUT_STRUCT.size  # 5
INPUT_LEN = INPUT_STRUCT.size  # 32

CAP_NET_RAW = 13

BASE_SLAVE_NAMES = ("TMCM-174", "TMCM-1632")
ARM_SLAVE_NAMES = ("TMCM-KR-841", "TMCM-1610")


class ControllerMode(enum.IntEnum):
    """``YouBotJointControllerMode`` (``ProtocolDefinitions.hpp``)."""

    MOTOR_STOP = 0
    POSITION_CONTROL = 1
    VELOCITY_CONTROL = 2
    NO_MORE_ACTION = 3
    SET_POSITION_TO_REFERENCE = 4
    CURRENT_MODE = 6
    INITIALIZE = 7


@dataclass(frozen=True, slots=True)
class SlaveOutput:
    """The 5-byte output image: a set-point and the controller mode it is for."""

    value: int
    mode: int = ControllerMode.MOTOR_STOP

    def pack(self) -> bytes:
        return encode_output(self.value, self.mode)


@dataclass(frozen=True, slots=True)
class SlaveInput:
    """The 32-byte input image."""

    actual_position: int
    actual_current: int
    actual_velocity: int
    error_flags: int
    target_position: int = 0
    target_current: int = 0
    target_velocity: int = 0
    ramp_generator_velocity: int = 0

    @property
    def flags(self) -> ErrorFlags:
        """The named bits of ``error_flags`` (:mod:`youbotloc.youbot.motors`)."""
        return ErrorFlags(self.error_flags & KNOWN_MASK)

    @property
    def faults(self) -> list[str]:
        return fault_names(self.error_flags)

    def pack(self) -> bytes:
        return encode_input(self)


def encode_output(value: int, mode: int) -> bytes:
    """Pack an output image; ``ValueError`` if ``value`` is not int32 or ``mode`` not a byte."""
    try:
        return OUTPUT_STRUCT.pack(int(value), int(mode))
    except struct.error as err:
        raise ValueError(f"EtherCAT output out of range: value={value}, mode={mode}") from err


def decode_output(data: bytes | bytearray | memoryview) -> SlaveOutput:
    """Parse a 5-byte output image."""
    data = _bytes(data, OUTPUT_LEN, "output")
    value, mode = OUTPUT_STRUCT.unpack(data)
    return SlaveOutput(value, mode)


def encode_input(inp: SlaveInput) -> bytes:
    """Pack a 32-byte input image (what a slave sends; used by fakes and tests)."""
    try:
        return INPUT_STRUCT.pack(inp.actual_position, inp.actual_current, inp.actual_velocity,
                                 inp.error_flags & 0xFFFFFFFF, inp.target_position,
                                 inp.target_current, inp.target_velocity,
                                 inp.ramp_generator_velocity)
    except struct.error as err:
        raise ValueError(f"EtherCAT input out of range: {inp}") from err


def decode_input(data: bytes | bytearray | memoryview) -> SlaveInput:
    """Parse a 32-byte input image; :class:`ProtocolError` on a wrong size."""
    data = _bytes(data, INPUT_LEN, "input")
    return SlaveInput(*INPUT_STRUCT.unpack(data))


def _bytes(data: Any, n: int, what: str) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"EtherCAT {what} image: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) != n:
        raise ProtocolError(f"EtherCAT {what} image: expected {n} bytes, got {len(data)} "
                            f"(is this slave a youBot motor controller?)")
    return data


# --------------------------------------------------------------------------------------------
# permissions


def has_cap_net_raw(status_path: str = "/proc/self/status") -> bool:
    """True if this process may open raw sockets (``CAP_NET_RAW`` in its effective set)."""
    try:
        with open(status_path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_NET_RAW & 1)
    except (OSError, ValueError, IndexError):
        pass
    return os.geteuid() == 0 if hasattr(os, "geteuid") else False


PERMISSION_HINT = ("EtherCAT needs CAP_NET_RAW: run youbotloc from its systemd unit "
                   "(AmbientCapabilities=CAP_NET_RAW) or grant it once with "
                   "'sudo setcap cap_net_raw+ep \"$(readlink -f $(which python3))\"'")


# --------------------------------------------------------------------------------------------
# master


@dataclass(frozen=True)
class EthercatConfig:
    """The ``transport:`` block of EtherCAT plugins."""

    interface: str = field(default="eth0", metadata={"min_len": 1})
    cycle_hz: float = field(default=1000.0, metadata={"min": 10.0, "max": 10000.0})
    #: ``ec_receive_processdata`` timeout (youbot-ethercat.cfg EtherCATTimeout_[usec] = 500)
    receive_timeout_us: int = field(default=500, metadata={"min": 50, "max": 1_000_000})
    #: consecutive working-counter errors before the link counts as lost
    max_wkc_errors: int = field(default=100, metadata={"min": 1})
    state_timeout_s: float = field(default=2.0, metadata={"gt": 0.0, "max": 60.0})

    def make(self, clock: Clock | None = None, *, pysoem_module: Any = None,
             check_permissions: bool = True) -> EthercatMaster:
        """The (closed) master these settings describe; plugins share one through
        :func:`shared_master`."""
        return EthercatMaster(self.interface, cycle_hz=self.cycle_hz,
                              receive_timeout_us=self.receive_timeout_us,
                              max_wkc_errors=self.max_wkc_errors,
                              state_timeout_s=self.state_timeout_s, clock=clock,
                              pysoem_module=pysoem_module, check_permissions=check_permissions)


@dataclass(frozen=True)
class SlaveInfo:
    """A slave found on the bus: 1-based position, its name and image sizes."""

    position: int
    name: str
    input_len: int
    output_len: int


@dataclass
class MasterStats:
    cycles: int = 0
    wkc_errors: int = 0
    consecutive_wkc_errors: int = 0
    overruns: int = 0
    last_wkc: int = 0
    expected_wkc: int = 0


class EthercatMaster:
    """A pysoem master running the process-data cycle in its own thread.

    Args:
        interface: network interface (``eth0``).
        cycle_hz: cycle rate.
        receive_timeout_us: receive timeout per cycle.
        max_wkc_errors: consecutive bad working counters before reads fail.
        state_timeout_s: how long to wait for SAFE-OP and OP.
        clock: stamps each receive (default host monotonic); the cycle is always paced on
            the host monotonic clock.
        pysoem_module: the pysoem module (tests inject a fake master through it).
        check_permissions: check ``CAP_NET_RAW`` before opening.
    """

    def __init__(self, interface: str, *, cycle_hz: float = 1000.0, receive_timeout_us: int = 500,
                 max_wkc_errors: int = 100, state_timeout_s: float = 2.0,
                 clock: Clock | None = None, pysoem_module: Any = None,
                 check_permissions: bool = True) -> None:
        if cycle_hz <= 0:
            raise ValueError("cycle_hz must be positive")
        self.interface = interface
        self.cycle_hz = cycle_hz
        self.receive_timeout_us = receive_timeout_us
        self.max_wkc_errors = max_wkc_errors
        self.state_timeout_s = state_timeout_s
        self.clock = clock or MonotonicClock()
        # the bus runs in real time, paced on the monotonic clock whatever the stamps are
        # read on: a virtual clock does not pass by itself, and a realtime one (the shim's
        # ``remote``) can be stepped back by NTP, which would stretch a cycle by the step
        self._pace: Clock = MonotonicClock()
        self._pysoem = pysoem_module
        self._check_permissions = check_permissions
        self.stats = MasterStats()
        self._master: Any = None
        self._lock = threading.Lock()
        self._inputs: dict[int, bytes] = {}
        self._outputs: dict[int, bytes] = {}
        self._input_t_ns = 0
        self._failure: DeviceIOError | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._slaves: list[SlaveInfo] = []
        self._new_cycle = threading.Condition(self._lock)
        self._users = 0

    # -- open / close -----------------------------------------------------------------------

    def _module(self) -> Any:
        if self._pysoem is None:
            try:
                import pysoem
            except ImportError as err:
                raise PluginError("EtherCAT needs pysoem (install it with: "
                                  "pip install 'youbotloc[ethercat]')") from err
            self._pysoem = pysoem
        return self._pysoem

    @property
    def is_open(self) -> bool:
        return self._master is not None

    def open(self) -> None:
        """Open the interface, find the slaves, go to OP and start the cycle thread.

        Opening an open master only counts one more user (base and arm share one bus, see
        :func:`shared_master`); each user calls :meth:`close` once.
        """
        if self._master is not None:
            self._users += 1
            return
        ps = self._module()
        if self._check_permissions and not has_cap_net_raw():
            raise PermissionDeniedError(f"cannot open EtherCAT interface {self.interface}: "
                                        f"the process lacks CAP_NET_RAW. {PERMISSION_HINT}")
        master = ps.Master()
        try:
            master.open(self.interface)
        except PermissionError as err:
            raise PermissionDeniedError(f"cannot open EtherCAT interface {self.interface}: "
                                        f"{err}. {PERMISSION_HINT}") from err
        except (ConnectionError, OSError) as err:
            raise DeviceIOError(f"cannot open EtherCAT interface {self.interface}: {err} "
                                f"(check the name with 'ip link')") from err
        try:
            n = master.config_init()
            if not n or n <= 0:
                raise DeviceIOError(f"no EtherCAT slaves found on {self.interface} (is the "
                                    f"youBot powered on and the cable in the right port?)")
            master.config_map()
            timeout_us = int(self.state_timeout_s * 1e6)
            if master.state_check(ps.SAFEOP_STATE, timeout_us) != ps.SAFEOP_STATE:
                raise DeviceIOError(f"EtherCAT slaves on {self.interface} did not reach "
                                    f"SAFE-OP: {self._states(master)}")
            self._slaves = [SlaveInfo(i + 1, str(s.name), len(bytes(s.input)),
                                      len(bytes(s.output)))
                            for i, s in enumerate(master.slaves)]
            self.stats.expected_wkc = int(getattr(master, "expected_wkc", 0) or 0)
            master.state = ps.OP_STATE
            master.send_processdata()
            master.receive_processdata(self.receive_timeout_us)
            master.write_state()
            if master.state_check(ps.OP_STATE, timeout_us) != ps.OP_STATE:
                raise DeviceIOError(f"EtherCAT slaves on {self.interface} did not reach OP: "
                                    f"{self._states(master)}")
        except DeviceIOError:
            self._safe_close(master)
            raise
        except Exception as err:
            self._safe_close(master)
            raise DeviceIOError(f"EtherCAT set-up on {self.interface} failed: {err}") from err
        with self._lock:  # a reopened (shared) master never sends an earlier session's set-points
            self._outputs = {}
            self._inputs = {}
            self._input_t_ns = 0
        self._master = master
        self._users = 1
        self._failure = None
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"ethercat-{self.interface}",
                                        daemon=True)
        self._thread.start()
        log.info("EtherCAT on %s: %d slaves in OP: %s", self.interface, len(self._slaves),
                 ", ".join(f"{s.position}:{s.name}" for s in self._slaves))

    @staticmethod
    def _states(master: Any) -> str:
        try:
            master.read_state()
            return ", ".join(f"{i + 1}:{s.name} state 0x{int(s.state):02x} AL 0x"
                             f"{int(s.al_status):04x}" for i, s in enumerate(master.slaves))
        except Exception as err:
            return f"(states unreadable: {err})"

    def _safe_close(self, master: Any) -> None:
        try:
            master.close()
        except Exception as err:
            log.debug("closing EtherCAT master: %s", err)

    def close(self) -> None:
        """Stop the cycle, take the slaves back to INIT and close the interface."""
        master = self._master
        if master is None:
            return
        self._users -= 1
        if self._users > 0:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._master = None
        try:
            ps = self._module()
            master.state = ps.INIT_STATE
            master.write_state()
        except Exception as err:
            log.debug("EtherCAT INIT on close: %s", err)
        self._safe_close(master)

    def __enter__(self) -> EthercatMaster:
        self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- slaves -----------------------------------------------------------------------------

    @property
    def slaves(self) -> list[SlaveInfo]:
        return list(self._slaves)

    def find_slaves(self, positions: Sequence[int], names: Iterable[str] = ()) -> list[SlaveInfo]:
        """Check that each position holds a youBot controller; return their infos.

        Raises:
            DeviceIOError: a slave is missing, has another name, or the wrong image sizes.
        """
        accepted = tuple(names)
        out = []
        for pos in positions:
            if not 1 <= pos <= len(self._slaves):
                raise DeviceIOError(f"EtherCAT slave {pos} missing on {self.interface}: found "
                                    f"{len(self._slaves)} slave(s) "
                                    f"({', '.join(s.name for s in self._slaves) or 'none'})")
            info = self._slaves[pos - 1]
            if accepted and not any(a.lower() in info.name.lower() for a in accepted):
                raise DeviceIOError(f"EtherCAT slave {pos} on {self.interface} is "
                                    f"{info.name!r}, expected one of {', '.join(accepted)}")
            if info.input_len != INPUT_LEN or info.output_len != OUTPUT_LEN:
                raise DeviceIOError(f"EtherCAT slave {pos} ({info.name}) has "
                                    f"{info.input_len}/{info.output_len}-byte images, expected "
                                    f"{INPUT_LEN}/{OUTPUT_LEN}")
            out.append(info)
        return out

    def _check(self) -> None:
        if self._failure is not None:
            raise self._failure
        if self._master is None:
            raise DeviceIOError(f"EtherCAT master on {self.interface} is not open")

    def write_output(self, position: int, out: SlaveOutput | bytes) -> None:
        """Set the output image the cycle thread sends to slave ``position`` from now on."""
        self._check()
        data = out.pack() if isinstance(out, SlaveOutput) else bytes(out)
        if len(data) != OUTPUT_LEN:
            raise ValueError(f"output image must be {OUTPUT_LEN} bytes")
        with self._lock:
            self._outputs[position] = data

    def read_input(self, position: int) -> SlaveInput:
        """The input image of slave ``position`` from the newest good cycle."""
        self._check()
        with self._lock:
            data = self._inputs.get(position)
        if data is None:
            raise DeviceIOError(f"no process data from EtherCAT slave {position} yet")
        return decode_input(data)

    def read_inputs(self, positions: Sequence[int]) -> tuple[int, list[SlaveInput]]:
        """(receive time on :attr:`clock`, input images) of one cycle, consistently."""
        self._check()
        with self._lock:
            t = self._input_t_ns
            raw = [self._inputs.get(p) for p in positions]
        missing = [p for p, d in zip(positions, raw) if d is None]
        if missing:
            raise DeviceIOError(f"no process data from EtherCAT slave(s) {missing} yet")
        return t, [decode_input(d) for d in raw if d is not None]

    @property
    def input_t_ns(self) -> int:
        """Time (on :attr:`clock`) of the receive the current input images come from."""
        with self._lock:
            return self._input_t_ns

    def wait_cycle(self, timeout_s: float = 1.0) -> bool:
        """Block until the next good cycle (real time); False on timeout."""
        with self._new_cycle:
            n = self.stats.cycles
            return self._new_cycle.wait_for(
                lambda: self.stats.cycles > n or self._failure is not None, timeout_s)

    # -- cycle ------------------------------------------------------------------------------

    def _run(self) -> None:
        period = s_to_ns(1.0 / self.cycle_hz)
        nxt = self._pace.now_ns()
        master = self._master
        slaves = list(master.slaves)
        while not self._stop.is_set():
            try:
                with self._lock:
                    outs = dict(self._outputs)
                for pos, data in outs.items():
                    slaves[pos - 1].output = data
                master.send_processdata()
                wkc = master.receive_processdata(self.receive_timeout_us)
                t = self.clock.now_ns()
            except Exception as err:
                self._fail(DeviceIOError(f"EtherCAT cycle on {self.interface} failed: {err}"))
                return
            expected = int(getattr(master, "expected_wkc", self.stats.expected_wkc) or 0)
            self.stats.last_wkc = wkc
            if wkc < expected:
                self.stats.wkc_errors += 1
                self.stats.consecutive_wkc_errors += 1
                if self.stats.consecutive_wkc_errors >= self.max_wkc_errors:
                    self._fail(DeviceIOError(
                        f"EtherCAT link on {self.interface} lost: working counter {wkc} < "
                        f"{expected} for {self.stats.consecutive_wkc_errors} cycles (cable, "
                        f"power, or a slave dropped off)"))
                    return
            else:
                images = {i + 1: bytes(s.input) for i, s in enumerate(slaves)}
                with self._new_cycle:
                    self.stats.consecutive_wkc_errors = 0
                    self.stats.cycles += 1
                    self._inputs = images
                    self._input_t_ns = t
                    self._new_cycle.notify_all()
            nxt += period
            now = self._pace.now_ns()
            if now > nxt:
                self.stats.overruns += 1
                nxt = now
            else:
                self._pace.sleep_until_ns(nxt)

    def _fail(self, err: DeviceIOError) -> None:
        log.error("%s", err)
        with self._new_cycle:
            self._failure = err
            self._new_cycle.notify_all()

    def describe(self) -> dict[str, Any]:
        return {"transport": "EthercatMaster", "interface": self.interface,
                "cycle_hz": self.cycle_hz,
                "slaves": [f"{s.position}:{s.name}" for s in self._slaves],
                "stats": dict(vars(self.stats))}


def shared_master(ctx: DeviceContext, config: EthercatConfig, *, pysoem_module: Any = None,
                  check_permissions: bool = True) -> EthercatMaster:
    """The one :class:`EthercatMaster` of ``config.interface`` in this device context.

    The youBot's base and arm controllers sit on the same bus, so the base and arm plugins
    share one master (one cycle thread): each calls ``open()`` and ``close()`` on it once.
    """
    def make() -> EthercatMaster:
        return config.make(ctx.clock, pysoem_module=pysoem_module,
                           check_permissions=check_permissions)
    master: EthercatMaster = ctx.shared(f"ethercat:{config.interface}", make)
    return master


def pysoem_missing(pysoem_module: Any = None) -> str | None:
    """Why an EtherCAT plugin cannot run here, or None when it can.

    Args:
        pysoem_module: an injected pysoem stand-in (tests); when given, nothing is imported.
    """
    if pysoem_module is not None:
        return None
    try:
        import pysoem  # noqa: F401
    except ImportError:
        return "pysoem is not installed (pip install 'youbotloc[ethercat]')"
    return None
