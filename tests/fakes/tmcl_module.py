"""Fake Trinamic TMCL modules that answer real frames on a pty or on python-can's virtual bus.

The real transports and drivers run on top unchanged: :class:`PtyTmclServer` gives a
``/dev/pts/N`` path that pyserial opens exactly like ``/dev/ttyUSB0``, and
:class:`CanTmclServer` answers on a ``virtual`` python-can channel.

* :class:`FakeTmclModule` is a generic multi-axis module (``axes`` motors) with per-axis
  parameters 0..4 (target/actual position, target/actual velocity, max positioning velocity;
  any other axis parameter is stored and read back), global parameters by ``(bank, index)``,
  ROR/ROL/MST/MVP/SAP/GAP/SGP/GGP/STAP/RSAP and command 136. Built-in dynamics: velocity mode
  integrates the actual position from the target velocity (motor rpm, ``ticks_per_rev`` per
  motor revolution); MVP moves towards the target at the max positioning velocity.
* ``motion(address, motor, t_s) -> (ticks, rpm) | None`` is the hook for scripted motion;
  :class:`ScriptedBaseMotion` scripts the youBot base (segments of constant body twist).
* Fault knobs on each module (:class:`Faults`): stay silent, corrupt checksums, answer an
  error status, send garbage.

Time comes from ``time_fn`` (seconds); pass a virtual clock's reading to stay deterministic.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TypeVar

from youbotloc.drivers import tmcl
from youbotloc.drivers.tmcl import Command, Status, TmclReply, TmclRequest
from youbotloc.types import Odometry, Pose2D
from youbotloc.youbot import mecanum

MotionHook = Callable[[int, int, float], "tuple[float, float] | None"]


@dataclass
class Faults:
    """Counters of faults to inject into the next replies (each decremented when used)."""

    silent: int = 0  # send no reply
    bad_checksum: int = 0  # serial: wrong checksum byte; CAN: a 5-byte payload
    garbage: int = 0  # send 4 junk bytes instead of a reply (serial) / wrong-length frame
    status: int | None = None  # answer this status instead of 100 (sticky until reset)
    status_count: int = 0  # how many replies get ``status`` (0 = all while set)
    foreign_first: int = 0  # send a reply for another command before the real one


@dataclass
class AxisState:
    """One motor: stored parameters plus the built-in dynamics state."""

    params: dict[int, int] = field(default_factory=dict)
    position: float = 0.0  # ticks, float for sub-tick integration
    velocity_rpm: float = 0.0
    mode: str = "velocity"  # or "position"
    target: float = 0.0


class FakeTmclModule:
    """A generic multi-axis TMCL module.

    Args:
        address: serial address and, by default, the CAN receive id.
        axes: number of motors (5 for an arm module, 1 per youBot wheel module).
        time_fn: seconds now (monotonic by default).
        motion: optional scripted motion hook, see the module docstring.
        ticks_per_rev: encoder ticks per motor revolution (youBot: 4000).
        initial_ticks: start position of every axis (e.g. near 2**31 to test wrap-around).
        firmware: the ASCII answer to command 136 type 0 (8 characters).
    """

    def __init__(self, address: int = 1, axes: int = 1, *,
                 time_fn: Callable[[], float] | None = None, motion: MotionHook | None = None,
                 ticks_per_rev: int = 4000,
                 initial_ticks: int = 0, firmware: str = "1632V200", host_address: int = 2) -> None:
        self.address = address
        self.host_address = host_address
        self.time_fn = time_fn or time.monotonic
        self.motion = motion
        self.ticks_per_rev = ticks_per_rev
        self.firmware = firmware
        self.axes = [AxisState(position=float(initial_ticks)) for _ in range(axes)]
        self.globals: dict[tuple[int, int], int] = {(0, 66): address, (0, 70): host_address,
                                                     (0, 71): address}
        self.faults = Faults()
        self.requests: list[TmclRequest] = []
        self._t_last = self.time_fn()
        self._lock = threading.Lock()

    # -- dynamics ---------------------------------------------------------------------------

    def _advance(self) -> None:
        t = self.time_fn()
        dt = max(0.0, t - self._t_last)
        self._t_last = t
        for ax in self.axes:
            if ax.mode == "velocity":
                ax.position += ax.velocity_rpm / 60.0 * self.ticks_per_rev * dt
            else:
                vmax = abs(ax.params.get(4, 1000)) / 60.0 * self.ticks_per_rev
                step = ax.target - ax.position
                ax.velocity_rpm = math.copysign(min(abs(step) / dt, vmax) if dt else 0.0, step) \
                    * 60.0 / self.ticks_per_rev
                ax.position += max(-vmax * dt, min(vmax * dt, step))

    def actual(self, motor: int) -> tuple[int, int]:
        """(actual position as int32 ticks, actual velocity rpm) of ``motor`` now."""
        ax = self.axes[motor]
        if self.motion is not None:
            got = self.motion(self.address, motor, self.time_fn())
            if got is not None:
                return tmcl.to_int32(int(math.floor(got[0]))), int(round(got[1]))
        return tmcl.to_int32(int(math.floor(ax.position))), int(round(ax.velocity_rpm))

    # -- protocol ---------------------------------------------------------------------------

    def handle(self, req: TmclRequest) -> TmclReply:
        """Execute one command and build the reply (before faults are applied)."""
        with self._lock:
            self.requests.append(req)
            self._advance()
            if self.faults.status is not None:  # a refused command is not executed
                status, value = self.faults.status, 0
                if self.faults.status_count:
                    self.faults.status_count -= 1
                    if not self.faults.status_count:
                        self.faults.status = None
            else:
                status, value = self._execute(req)
            return TmclReply(self.host_address, self.address, status, req.command, value)

    def _execute(self, req: TmclRequest) -> tuple[int, int]:
        c, t, m, v = req.command, req.type, req.motor, req.value
        axis_cmds = (Command.ROR, Command.ROL, Command.MST, Command.MVP, Command.SAP,
                     Command.GAP, Command.STAP, Command.RSAP)
        if c in axis_cmds and not 0 <= m < len(self.axes):
            return Status.INVALID_VALUE, 0
        if c in (Command.ROR, Command.ROL):
            ax = self.axes[m]
            ax.mode, ax.velocity_rpm = "velocity", float(v if c == Command.ROR else -v)
            ax.params[2] = int(ax.velocity_rpm)
            return Status.SUCCESS, v
        if c == Command.MST:
            ax = self.axes[m]
            ax.mode, ax.velocity_rpm = "velocity", 0.0
            ax.params[2] = 0
            return Status.SUCCESS, 0
        if c == Command.MVP:
            ax = self.axes[m]
            if t not in (0, 1):
                return Status.WRONG_TYPE, 0
            ax.mode = "position"
            ax.target = float(v) if t == 0 else ax.position + v
            ax.params[0] = int(ax.target)
            return Status.SUCCESS, v
        if c == Command.SAP:
            ax = self.axes[m]
            if t == 1:
                ax.position = float(v)
            elif t == 2:
                ax.mode, ax.velocity_rpm = "velocity", float(v)
            elif t == 0:
                ax.mode, ax.target = "position", float(v)
            ax.params[t] = v
            return Status.SUCCESS, v
        if c == Command.GAP:
            pos, rpm = self.actual(m)
            if t == 1:
                return Status.SUCCESS, pos
            if t == 3:
                return Status.SUCCESS, rpm
            return Status.SUCCESS, self.axes[m].params.get(t, 0)
        if c in (Command.STAP, Command.RSAP, Command.STGP, Command.RSGP):
            return Status.SUCCESS, v
        if c == Command.SGP:
            self.globals[(m, t)] = v
            return Status.SUCCESS, v
        if c == Command.GGP:
            return Status.SUCCESS, self.globals.get((m, t), 0)
        if c == Command.GET_FIRMWARE_VERSION and t == 1:
            return Status.SUCCESS, 0x06600200
        return Status.INVALID_COMMAND, 0


class FakeTmclBus:
    """Several modules on one line, routed by address (serial) or CAN id."""

    def __init__(self, modules: Iterable[FakeTmclModule]) -> None:
        self.modules = {m.address: m for m in modules}

    def __getitem__(self, address: int) -> FakeTmclModule:
        return self.modules[address]

    def set_faults(self, **kw: int | None) -> None:
        for m in self.modules.values():
            for k, v in kw.items():
                setattr(m.faults, k, v)


def _take(faults: Faults, name: str) -> bool:
    n = getattr(faults, name)
    if n:
        setattr(faults, name, n - 1)
        return True
    return False


_S = TypeVar("_S", bound="_Server")


class _Server:
    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_in = 0

    def start(self: _S) -> _S:
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._cleanup()

    def _cleanup(self) -> None:
        pass

    def _run(self) -> None:
        raise NotImplementedError

    def __enter__(self: _S) -> _S:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class PtyTmclServer(_Server):
    """Serves a :class:`FakeTmclBus` on a pseudo-terminal; open :attr:`port` with pyserial.

    A frame with a bad checksum gets a status-1 reply (as real modules do); a frame for an
    unknown address gets no reply (RS-485 multi-drop).
    """

    def __init__(self, bus: FakeTmclBus | FakeTmclModule) -> None:
        super().__init__()
        self.bus = bus if isinstance(bus, FakeTmclBus) else FakeTmclBus([bus])
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)

    def _cleanup(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.02)
            if not r:
                continue
            try:
                chunk = os.read(self._master, 256)
            except OSError:
                return
            buf += chunk
            while len(buf) >= tmcl.FRAME_LEN:
                frame, buf = buf[:tmcl.FRAME_LEN], buf[tmcl.FRAME_LEN:]
                self.frames_in += 1
                out = self._answer(frame)
                if out:
                    os.write(self._master, out)

    def _answer(self, frame: bytes) -> bytes:
        module = self.bus.modules.get(frame[0])
        if module is None:
            return b""
        try:
            req = tmcl.decode_command(frame)
        except Exception:
            return tmcl.encode_reply(module.host_address, module.address,
                                     Status.WRONG_CHECKSUM, frame[1], 0)
        f = module.faults
        if _take(f, "silent"):
            module.requests.append(req)
            return b""
        if req.command == Command.GET_FIRMWARE_VERSION and req.type == 0:
            module.requests.append(req)
            return bytes([module.host_address]) + module.firmware.encode("ascii")[:8].ljust(8)
        reply = module.handle(req)
        out = tmcl.encode_reply(reply.reply_address, reply.module_address, reply.status,
                                reply.command, reply.value)
        pre = b""
        if _take(f, "foreign_first"):
            pre = tmcl.encode_reply(reply.reply_address, reply.module_address, 100,
                                    (reply.command + 1) & 0xFF, 0)
        if _take(f, "bad_checksum"):
            out = out[:8] + bytes([(out[8] + 1) & 0xFF])
        if _take(f, "garbage"):
            out = b"\xde\xad\xbe\xef"
        return pre + out


class CanTmclServer(_Server):
    """Serves a :class:`FakeTmclBus` on a python-can ``virtual`` channel.

    Requests arrive on each module's receive id (``module_ids`` address -> CAN id, default the
    address); replies go out on ``host_id`` with the module's CAN id in byte 0.
    """

    def __init__(self, bus: FakeTmclBus | FakeTmclModule, channel: str, *, host_id: int = 2,
                 module_ids: dict[int, int] | None = None) -> None:
        import can
        super().__init__()
        self.bus = bus if isinstance(bus, FakeTmclBus) else FakeTmclBus([bus])
        self.channel = channel
        self.host_id = host_id
        ids = module_ids or {}
        self.by_can_id = {ids.get(a, a): m for a, m in self.bus.modules.items()}
        self._can = can.Bus(interface="virtual", channel=channel)

    def _cleanup(self) -> None:
        self._can.shutdown()

    def _run(self) -> None:
        import can
        while not self._stop.is_set():
            msg = self._can.recv(0.02)
            if msg is None:
                continue
            module = self.by_can_id.get(msg.arbitration_id)
            if module is None:
                continue
            self.frames_in += 1
            try:
                req = tmcl.decode_can_request(bytes(msg.data), module.address)
            except Exception:
                continue
            f = module.faults
            if _take(f, "silent"):
                module.requests.append(req)
                continue
            reply = module.handle(req)
            data = tmcl.encode_can_reply(msg.arbitration_id & 0xFF, reply.status, reply.command,
                                         reply.value)
            if _take(f, "foreign_first"):
                other = tmcl.encode_can_reply(msg.arbitration_id & 0xFF, 100,
                                              (reply.command + 1) & 0xFF, 0)
                self._can.send(can.Message(arbitration_id=self.host_id, data=other,
                                           is_extended_id=False))
            if _take(f, "bad_checksum") or _take(f, "garbage"):
                data = data[:5]
            self._can.send(can.Message(arbitration_id=self.host_id, data=data,
                                       is_extended_id=False))


# --------------------------------------------------------------------------------------------
# scripted youBot base motion


def reference_wheel_speeds(vx: float, vy: float, wz: float, geo: mecanum.BaseGeometry
                           ) -> tuple[float, float, float, float]:
    """Wheel rad/s of a body twist, written out as the reference §1.3 matrix (youbot_driver's
    ``cartesianVelocityToWheelVelocities``): the fakes' own oracle, so what they serve does not
    come from :func:`mecanum.inverse`, which the driver under test uses."""
    r, s = geo.wheel_radius_m, geo.slide_ratio
    turn = (geo.wheelbase_m + geo.track_m) / 2.0
    rows = ((-1.0, 1.0 / s, turn), (1.0, 1.0 / s, turn), (-1.0, -1.0 / s, turn),
            (1.0, -1.0 / s, turn))
    a, b, c, d = ((cx * vx + cy * vy + ct * wz) / r for cx, cy, ct in rows)
    return a, b, c, d


def motor_units(angle_rad: float, rate_rad_s: float, wheel: int, geo: mecanum.BaseGeometry
                ) -> tuple[float, float]:
    """(motor ticks, motor rpm) of a wheel angle and rate: the motor turns ``1 / gear_ratio``
    times per wheel turn, ``ticks_per_round`` ticks per motor turn (reference §1.1, §2.3)."""
    sign = -1.0 if geo.inverted[wheel] else 1.0
    motor_rounds = angle_rad / (2.0 * math.pi) / geo.gear_ratio
    motor_rpm = rate_rad_s / (2.0 * math.pi) / geo.gear_ratio * 60.0
    return sign * motor_rounds * geo.ticks_per_round, sign * motor_rpm


class ScriptedBaseMotion:
    """The youBot base driving segments of constant body twist ``(duration_s, vx, vy, wz)``.

    ``hook`` plugs into :class:`FakeTmclModule` (``motion=``); wheel ``i`` (LF, RF, LB, RB) is
    module ``addresses[i]`` motor ``motors[i]``. :meth:`true_pose` integrates the twist exactly
    (arcs), for comparison with the driver's odometry.
    """

    def __init__(self, segments: list[tuple[float, float, float, float]], *,
                 geometry: mecanum.BaseGeometry = mecanum.DEFAULT_GEOMETRY, t0: float = 0.0,
                 addresses: tuple[int, ...] = (1, 2, 3, 4), motors: tuple[int, ...] = (0, 0, 0, 0),
                 initial_ticks: tuple[int, ...] = (0, 0, 0, 0)) -> None:
        self.segments = segments
        self.geo = geometry
        self.t0 = t0
        self.wheel_of = {(a, m): i for i, (a, m) in enumerate(zip(addresses, motors))}
        self.initial_ticks = initial_ticks

    def _twist_at(self, t: float) -> tuple[float, float, float, float, float]:
        """(segment start, segment end, vx, vy, wz) active at time ``t`` after t0."""
        start = 0.0
        for dur, vx, vy, wz in self.segments:
            if t < start + dur:
                return start, start + dur, vx, vy, wz
            start += dur
        return start, math.inf, 0.0, 0.0, 0.0

    def wheel(self, i: int, t_s: float) -> tuple[float, float]:
        """(motor ticks, motor rpm) of wheel ``i`` at absolute time ``t_s``."""
        t = max(0.0, t_s - self.t0)
        angle = rate = start = 0.0
        for dur, vx, vy, wz in self.segments:
            w = reference_wheel_speeds(vx, vy, wz, self.geo)[i]
            span = min(dur, t - start)
            if span <= 0:
                break
            angle += w * span
            if t < start + dur:
                rate = w
            start += dur
        ticks, rpm = motor_units(angle, rate, i, self.geo)
        return ticks + self.initial_ticks[i], rpm

    def hook(self, address: int, motor: int, t_s: float) -> tuple[float, float] | None:
        i = self.wheel_of.get((address, motor))
        return None if i is None else self.wheel(i, t_s)

    def true_pose(self, t_s: float) -> Pose2D:
        """The exact pose (odom frame) at ``t_s``: each segment is an arc."""
        t = max(0.0, t_s - self.t0)
        x = y = yaw = 0.0
        start = 0.0
        for dur, vx, vy, wz in self.segments:
            span = min(dur, t - start)
            if span <= 0:
                break
            if abs(wz) < 1e-12:
                c, s = math.cos(yaw), math.sin(yaw)
                x += (vx * c - vy * s) * span
                y += (vx * s + vy * c) * span
            else:
                y1 = yaw + wz * span
                # integral of R(yaw(t)) [vx, vy] dt
                ds, dc = math.sin(y1) - math.sin(yaw), math.cos(y1) - math.cos(yaw)
                x += (vx * ds + vy * dc) / wz
                y += (-vx * dc + vy * ds) / wz
            yaw += wz * span
            start += dur
        return Pose2D(x, y, yaw)


def assert_pose_close(odo: Odometry, true: Pose2D, tol: float = 3e-3) -> None:
    """The driver's odometry ``odo`` lies within ``tol`` (m, rad) of the script's ``true`` pose."""
    assert abs(odo.x - true.x) < tol, (odo, true)
    assert abs(odo.y - true.y) < tol, (odo, true)
    assert abs(odo.yaw - true.yaw) < tol, (odo, true)


def youbot_base_modules(motion: ScriptedBaseMotion | None = None, *,
                        time_fn: Callable[[], float] | None = None,
                        addresses: tuple[int, ...] = (1, 2, 3, 4)) -> FakeTmclBus:
    """Four single-axis wheel modules (LF, RF, LB, RB) driven by ``motion``."""
    return FakeTmclBus(FakeTmclModule(a, 1, time_fn=time_fn,
                                      motion=motion.hook if motion else None)
                       for a in addresses)
