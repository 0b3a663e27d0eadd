"""Transports that move TMCL frames and EtherCAT process data; one interface for all drivers.

Every transport is a context manager with ``open()`` / ``close()`` (idempotent), a
``stats`` counter object and ``describe()``. Two families:

**TMCL request/reply** (:class:`TmclTransport`): :class:`SerialTmclTransport` (pyserial, any
URL ``serial_for_url`` accepts: ``/dev/ttyUSB0``, ``/dev/pts/5``, ``loop://``, ``rfc2217://``)
and :class:`CanTmclTransport` (python-can, any interface: ``socketcan``, ``slcan``, ``pcan``,
``virtual``...). The one call drivers use::

    with SerialTmclTransport("/dev/ttyUSB0", baudrate=9600) as t:
        ticks = t.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0)   # -> int
        t.request(1, Command.SAP, AxisParam.TARGET_VELOCITY, 0, 500)

``request(module, command, type, motor, value=0) -> int`` sends one command, waits for its
reply (one command in flight at a time, as the protocol requires; a lock serialises threads),
retries ``retries`` times on a timeout or a corrupt reply (never a relative move), and
returns the reply's value. It raises
:class:`~youbotloc.errors.DeviceTimeoutError` (no reply within ``reply_timeout_s``),
:class:`~youbotloc.errors.ProtocolError` (bad checksum or length, persistent mismatch),
:class:`~youbotloc.errors.DeviceStatusError` (the module answered with an error status) or
:class:`~youbotloc.errors.DeviceIOError` (the port or bus failed). ``exchange(TmclRequest)``
returns the raw :class:`~youbotloc.drivers.tmcl.TmclReply` without the status check.
``reply_timeout_s`` and ``retries`` are class attributes (tests shrink them) that the
constructor may override per instance.

Module addressing: on serial ``module`` is the module's serial address (global parameter 66,
usually 1). On CAN ``module`` is a logical address mapped to the module's receive CAN id by
``module_ids`` (default: the same number); replies are expected on ``host_id`` (default 2)
with the module's id in byte 0 and the command in byte 2.

**EtherCAT process data** (:class:`youbotloc.drivers.ethercat.EthercatMaster`, re-exported
here as :class:`EthercatTransport`): a pysoem master with its own cycle thread (default 1 kHz)
that exposes per-slave images: ``read_input(position) -> SlaveInput``,
``write_output(position, SlaveOutput)``, ``slaves`` and ``find_slaves(...)``.

The frozen ``*TransportConfig`` dataclasses are the ``params`` blocks base and arm plugins
embed (``transport: {port: /dev/ttyUSB0, baudrate: 9600}``); ``config.make()`` builds the
transport, and is the one way a driver gets one (:class:`TmclTransportConfig` names what a
TMCL driver's ``transport`` block offers; the axis group of :mod:`youbotloc.drivers.axes`
calls it on open).
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol, TypeVar

from youbotloc.drivers import ethercat, tmcl
from youbotloc.drivers.tmcl import TmclReply, TmclRequest
from youbotloc.errors import (
    DeviceIOError,
    DeviceTimeoutError,
    PermissionDeniedError,
    PluginError,
    ProtocolError,
)

log = logging.getLogger(__name__)

_T = TypeVar("_T", bound="Transport")

__all__ = [
    "CanTmclTransport", "CanTransportConfig", "SerialTmclTransport",
    "SerialTransportConfig", "TmclTransport", "TmclTransportConfig", "Transport", "TransportStats",
]


@dataclass
class TransportStats:
    """Counters since open. ``last_rtt_ns`` is the last request's round trip (host monotonic)."""

    requests: int = 0
    replies: int = 0
    timeouts: int = 0
    retries: int = 0
    checksum_errors: int = 0
    foreign_replies: int = 0
    status_errors: int = 0
    bus_errors: int = 0
    last_rtt_ns: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class Transport(abc.ABC):
    """Open/close, context manager and statistics shared by every transport."""

    def __init__(self) -> None:
        self.stats = TransportStats()
        self._opened = False

    @property
    def is_open(self) -> bool:
        return self._opened

    def open(self) -> None:
        """Acquire the port, bus or interface (no-op if open)."""
        if self._opened:
            return
        self._open()
        self._opened = True

    def close(self) -> None:
        """Release it; safe to call twice."""
        if not self._opened:
            return
        self._opened = False
        self._close()

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    def __enter__(self: _T) -> _T:
        self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        """Facts for session metadata and ``doctor``."""
        return {"transport": type(self).__name__, "stats": self.stats.as_dict()}


class TmclTransport(Transport):
    """A TMCL request/reply channel. Subclasses implement :meth:`_exchange` (one try)."""

    #: seconds to wait for a reply (class default; tests shrink it)
    reply_timeout_s: ClassVar[float] = 0.1
    #: how many times a timed-out request is sent again
    retries: ClassVar[int] = 1

    def __init__(self, *, reply_timeout_s: float | None = None, retries: int | None = None) -> None:
        super().__init__()
        if reply_timeout_s is not None:
            if reply_timeout_s <= 0:
                raise ValueError("reply_timeout_s must be positive")
            self.reply_timeout_s = reply_timeout_s  # type: ignore[misc]
        if retries is not None:
            if retries < 0:
                raise ValueError("retries must be >= 0")
            self.retries = retries  # type: ignore[misc]
        self._lock = threading.Lock()

    def request(self, module: int, command: int, type: int, motor: int = 0, value: int = 0) -> int:
        """Send one command and return the reply's value (status checked).

        Raises:
            DeviceTimeoutError, ProtocolError, DeviceStatusError, DeviceIOError.
        """
        req = TmclRequest(module, int(command), int(type), motor, value)
        reply = self.exchange(req)
        try:
            return tmcl.check_status(req, reply)
        except Exception:
            self.stats.status_errors += 1
            raise

    def exchange(self, req: TmclRequest) -> TmclReply:
        """Send ``req`` and return the matching reply, without checking its status."""
        if not self._opened:
            raise DeviceIOError(f"{type(self).__name__} is not open")
        with self._lock:
            last: Exception | None = None
            for attempt in range(self.retries + 1):
                if attempt:
                    self.stats.retries += 1
                    log.debug("retrying %s (attempt %d)", req, attempt + 1)
                self.stats.requests += 1
                t0 = time.monotonic_ns()
                try:
                    reply = self._exchange(req)
                except DeviceTimeoutError as err:
                    self.stats.timeouts += 1
                    last = err
                    continue
                except ProtocolError as err:
                    # line noise: send again unless repeating the command would move twice
                    if req.command == tmcl.Command.MVP and req.type == tmcl.MvpType.REL:
                        raise
                    last = err
                    continue
                self.stats.last_rtt_ns = time.monotonic_ns() - t0
                self.stats.replies += 1
                return reply
            assert last is not None
            raise last

    @abc.abstractmethod
    def _exchange(self, req: TmclRequest) -> TmclReply:
        """One try: send ``req``, wait up to ``reply_timeout_s`` for the matching reply."""


# --------------------------------------------------------------------------------------------
# serial


class SerialTmclTransport(TmclTransport):
    """TMCL over a serial port (RS-485/RS-232/USB) with pyserial.

    Args:
        port: a device path or any pyserial URL.
        baudrate: the module's rate (global parameter 65). Sources disagree on the factory
            default (9600 vs 115200): read it on the real module.
        reply_timeout_s, retries: override the class defaults.
        serial_factory: makes the port (default ``serial.serial_for_url``); tests may inject.
    """

    def __init__(self, port: str, *, baudrate: int = 9600, reply_timeout_s: float | None = None,
                 retries: int | None = None,
                 serial_factory: Callable[..., Any] | None = None) -> None:
        super().__init__(reply_timeout_s=reply_timeout_s, retries=retries)
        self.port = port
        self.baudrate = baudrate
        self._factory = serial_factory
        self._ser: Any = None
        self._dirty = False

    def _open(self) -> None:
        import serial
        factory = self._factory or serial.serial_for_url
        try:
            self._ser = factory(self.port, baudrate=self.baudrate, timeout=self.reply_timeout_s,
                                write_timeout=max(1.0, self.reply_timeout_s))
        except serial.SerialException as err:
            cause = err.__context__ if isinstance(err.__context__, OSError) else None
            errno_ = getattr(err, "errno", None) or getattr(cause, "errno", None)
            if errno_ == 13 or "Permission denied" in str(err):
                raise PermissionDeniedError(
                    f"cannot open serial port {self.port}: permission denied (add the user to "
                    f"the 'dialout' group: sudo usermod -aG dialout $USER, then log in again)"
                ) from err
            raise DeviceIOError(f"cannot open serial port {self.port}: {err}") from err
        except (OSError, ValueError) as err:
            raise DeviceIOError(f"cannot open serial port {self.port}: {err}") from err
        self._dirty = True

    def _close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception as err:
                log.debug("closing %s: %s", self.port, err)

    def _flush(self) -> None:
        try:
            self._ser.reset_input_buffer()
        except Exception as err:
            raise DeviceIOError(f"serial port {self.port}: {err}") from err
        self._dirty = False

    def _read_frame(self, deadline: float) -> bytes:
        buf = b""
        while len(buf) < tmcl.FRAME_LEN:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self._ser.timeout = remaining
            chunk = self._ser.read(tmcl.FRAME_LEN - len(buf))
            if chunk:
                buf += chunk
        return buf

    def _exchange(self, req: TmclRequest) -> TmclReply:
        import serial
        frame = tmcl.encode_request(req)
        try:
            if self._dirty:
                self._flush()
            self._ser.write(frame)
            self._ser.flush()
            deadline = time.monotonic() + self.reply_timeout_s
            while True:
                data = self._read_frame(deadline)
                if len(data) < tmcl.FRAME_LEN:
                    self._dirty = True
                    got = f" (got {len(data)} bytes: {data.hex(' ')})" if data else ""
                    raise DeviceTimeoutError(f"no TMCL reply from module {req.address} on "
                                             f"{self.port} within {self.reply_timeout_s:.3f} s "
                                             f"to {req}{got}")
                try:
                    reply = tmcl.decode_reply(data)
                except ProtocolError as err:
                    self.stats.checksum_errors += 1
                    self._dirty = True
                    raise ProtocolError(f"{self.port}: {err}") from None
                if reply.command == req.command and reply.module_address == req.address:
                    return reply
                self.stats.foreign_replies += 1
                log.debug("%s: dropping reply %s while waiting for %s", self.port, reply, req)
        except serial.SerialException as err:
            self._dirty = True
            raise DeviceIOError(f"serial port {self.port}: {err}") from err
        except OSError as err:
            if isinstance(err, (DeviceIOError, DeviceTimeoutError)):
                raise
            self._dirty = True
            raise DeviceIOError(f"serial port {self.port}: {err}") from err

    def firmware_version(self, module: int) -> str:
        """Command 136 type 0: the module's ASCII firmware string (that reply has no checksum)."""
        with self._lock:
            if self._dirty:
                self._flush()
            self._ser.write(tmcl.encode_command(module, tmcl.Command.GET_FIRMWARE_VERSION, 0, 0))
            data = self._read_frame(time.monotonic() + self.reply_timeout_s)
        if len(data) < tmcl.FRAME_LEN:
            self._dirty = True
            raise DeviceTimeoutError(f"no firmware version from module {module} on {self.port}")
        return data[1:].decode("ascii", errors="replace").strip("\x00 ")

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "port": self.port, "baudrate": self.baudrate}


# --------------------------------------------------------------------------------------------
# CAN


class CanTmclTransport(TmclTransport):
    """TMCL over CAN with python-can (7-byte payloads, standard 11-bit ids).

    Args:
        channel: the python-can channel (``can0``, ``/dev/ttyACM0@115200`` for slcan, ...).
        interface: the python-can interface name.
        bitrate: bus bit rate (None: leave the interface's setting, e.g. socketcan's ``ip link``).
        host_id: the CAN id replies come on (module's global parameter 70; default 2).
        module_ids: logical module address -> the module's receive CAN id (default identity).
        bus: an already open ``can.BusABC`` to use instead of opening one (not closed by us).
        bus_kwargs: extra keyword arguments for ``can.Bus``.
    """

    def __init__(self, channel: str, *, interface: str = "socketcan",
                 bitrate: int | None = 1_000_000, host_id: int = 2,
                 module_ids: Mapping[int, int] | None = None, bus: Any = None,
                 bus_kwargs: Mapping[str, Any] | None = None,
                 reply_timeout_s: float | None = None, retries: int | None = None) -> None:
        super().__init__(reply_timeout_s=reply_timeout_s, retries=retries)
        self.channel = channel
        self.interface = interface
        self.bitrate = bitrate
        self.host_id = host_id
        self.module_ids = dict(module_ids or {})
        self._external_bus = bus
        self._bus_kwargs = dict(bus_kwargs or {})
        self._bus: Any = None

    def can_id(self, module: int) -> int:
        """The receive CAN id of logical module ``module``."""
        return self.module_ids.get(module, module)

    def _open(self) -> None:
        import can
        if self._external_bus is not None:
            self._bus = self._external_bus
            return
        kwargs: dict[str, Any] = dict(self._bus_kwargs)
        if self.bitrate is not None and self.interface != "socketcan":
            kwargs.setdefault("bitrate", self.bitrate)
        kwargs.setdefault("can_filters", [{"can_id": self.host_id, "can_mask": 0x7FF,
                                           "extended": False}])
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except can.CanInterfaceNotImplementedError as err:
            raise PluginError(f"python-can interface {self.interface!r} is not available: "
                              f"{err}") from err
        except (can.CanError, OSError, ValueError) as err:
            if isinstance(err, PermissionError):
                raise PermissionDeniedError(f"cannot open CAN {self.interface} channel "
                                            f"{self.channel}: {err}") from err
            raise DeviceIOError(f"cannot open CAN {self.interface} channel {self.channel}: "
                                f"{err} (is the interface up? ip link set {self.channel} up "
                                f"type can bitrate {self.bitrate or 1000000})") from err

    def _close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None and bus is not self._external_bus:
            try:
                bus.shutdown()
            except Exception as err:
                log.debug("CAN shutdown: %s", err)

    def _exchange(self, req: TmclRequest) -> TmclReply:
        import can
        cid = self.can_id(req.address)
        payload = tmcl.encode_can_request(req.command, req.type, req.motor, req.value)
        try:
            while self._bus.recv(0) is not None:  # drop stale replies
                self.stats.foreign_replies += 1
            self._bus.send(can.Message(arbitration_id=cid, data=payload, is_extended_id=False),
                           timeout=self.reply_timeout_s)
            deadline = time.monotonic() + self.reply_timeout_s
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeoutError(
                        f"no TMCL reply from module {req.address} (CAN id 0x{cid:03x}) on "
                        f"{self.channel} within {self.reply_timeout_s:.3f} s to {req}")
                msg = self._bus.recv(remaining)
                if msg is None:
                    continue
                if msg.is_error_frame:
                    self.stats.bus_errors += 1
                    continue
                if msg.arbitration_id != self.host_id or msg.is_remote_frame:
                    self.stats.foreign_replies += 1
                    continue
                try:
                    reply = tmcl.decode_can_reply(bytes(msg.data), msg.arbitration_id)
                except ProtocolError as err:
                    self.stats.checksum_errors += 1
                    raise ProtocolError(f"CAN {self.channel}: {err}") from None
                if reply.module_address != (cid & 0xFF) or reply.command != req.command:
                    self.stats.foreign_replies += 1
                    continue
                return dataclasses.replace(reply, module_address=req.address)
        except can.CanError as err:
            self.stats.bus_errors += 1
            raise DeviceIOError(f"CAN bus error on {self.interface} {self.channel}: "
                                f"{err}") from err

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "interface": self.interface, "channel": self.channel,
                "bitrate": self.bitrate, "host_id": self.host_id}


# --------------------------------------------------------------------------------------------
# configs (the ``transport:`` block of base/arm plugin params)


class TmclTransportConfig(Protocol):
    """The ``transport:`` block of a TMCL plugin: whatever it holds, ``make()`` builds the
    (closed) transport."""

    def make(self) -> TmclTransport: ...


@dataclass(frozen=True)
class SerialTransportConfig:
    """``port`` (device or pyserial URL), ``baudrate``, reply timeout and retries."""

    port: str = field(default="/dev/ttyUSB0", metadata={"min_len": 1})
    baudrate: int = field(default=9600, metadata={"min": 300, "max": 4_000_000})
    reply_timeout_s: float = field(default=0.1, metadata={"gt": 0.0, "max": 10.0})
    retries: int = field(default=1, metadata={"min": 0, "max": 10})

    def make(self) -> SerialTmclTransport:
        return SerialTmclTransport(self.port, baudrate=self.baudrate,
                                   reply_timeout_s=self.reply_timeout_s, retries=self.retries)


@dataclass(frozen=True)
class CanTransportConfig:
    """python-can ``interface`` and ``channel``, ``bitrate``, ``host_id`` and module ids."""

    channel: str = field(default="can0", metadata={"min_len": 1})
    interface: str = field(default="socketcan", metadata={"min_len": 1})
    bitrate: int | None = field(default=1_000_000, metadata={"min": 10_000, "max": 1_000_000})
    host_id: int = field(default=2, metadata={"min": 0, "max": 0x7FF})
    #: logical module address (as a string key, YAML-friendly) -> receive CAN id
    module_ids: dict[str, int] = field(default_factory=dict)
    reply_timeout_s: float = field(default=0.05, metadata={"gt": 0.0, "max": 10.0})
    retries: int = field(default=1, metadata={"min": 0, "max": 10})
    #: extra keyword arguments for ``can.Bus`` (e.g. ``{tty_baudrate: 115200}`` for slcan)
    options: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        for k, v in self.module_ids.items():
            if not k.isdigit() or not 0 <= v <= 0x7FF:
                raise ValueError(f"module_ids: {k}: {v} must map a module number to an 11-bit id")

    def make(self, bus: Any = None) -> CanTmclTransport:
        return CanTmclTransport(self.channel, interface=self.interface, bitrate=self.bitrate,
                                host_id=self.host_id,
                                module_ids={int(k): v for k, v in self.module_ids.items()},
                                bus=bus, bus_kwargs=self.options,
                                reply_timeout_s=self.reply_timeout_s, retries=self.retries)


def __getattr__(name: str) -> Any:
    # EtherCAT lives in its own module (it needs pysoem); re-exported lazily.
    if name in ("EthercatTransport", "EthercatMaster", "EthercatTransportConfig"):
        return {"EthercatTransport": ethercat.EthercatMaster,
                "EthercatMaster": ethercat.EthercatMaster,
                "EthercatTransportConfig": ethercat.EthercatConfig}[name]
    raise AttributeError(name)
