"""A seeded UDP fault relay on loopback: the network between the Jetson and the youBot PC, faulted.

:class:`FaultRelay` sits between a client and a server on ``127.0.0.1``. The client sends to
:attr:`FaultRelay.address` instead of the server; the relay forwards each datagram to the
server from a socket of its own per client (so the server sees the relay, as behind a NAT) and
the replies back to that client. Each direction has its own :class:`Faults`, so the delay can
be asymmetric:

* ``delay_s`` and ``jitter_s``: each datagram is held ``delay_s + U(-jitter_s, +jitter_s)``
  (never less than 0), the uniform spread of netem's ``delay D J`` without a distribution
  table; a jitter above the packet spacing reorders like netem does;
* ``loss``: the probability that a datagram is dropped;
* ``duplicate``: the probability that a delivered datagram arrives twice (the copy has a delay
  of its own, so it may arrive first);
* ``reorder``: the probability that a datagram is held back another ``reorder_s`` (later
  datagrams overtake it).

:meth:`FaultRelay.outage` cuts the link for N seconds: every datagram that reaches the relay in
that window, in either direction, is dropped. The relay is deterministic from its seed: each
direction draws from its own generator, the same number of draws per datagram whatever
happens to it, so the n-th datagram of a direction meets the same fate in every run (only an
outage, which is a window of real time, depends on when datagrams come). It is bounded (at
most ``max_queue`` datagrams in flight and ``max_peers`` clients; beyond, datagrams are
dropped and counted as ``overflow``) and stops by itself after ``lifetime_s``. What it did is
counted per direction in :attr:`FaultRelay.stats`.

Only loopback addresses are accepted, for the relay and for the server behind it.

``netem_on_loopback()`` tells whether this kernel has the netem qdisc (a user and network
namespace of one's own, ``tc qdisc add dev lo root netem``), for tests that use it as well
where it exists; here it answers "Specified qdisc kind is unknown".
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import heapq
import math
import random
import select
import shutil
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from youbotloc.clock import REMOTE, Clock, DriftingClock, RealtimeClock
from youbotloc.interfaces import ArmDriver, BaseDriver
from youbotloc.udp import UdpService, is_loopback, udp_socket

#: the two directions, as the counters and the faults name them
TO_SERVER = "to_server"
TO_CLIENT = "to_client"

MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Faults:
    """What happens to the datagrams of one direction (seconds, probabilities 0..1)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s", "reorder_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be 0..10 s, got {v!r}")
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability 0..1, got {v!r}")


@dataclass
class PathStats:
    """Counters of one direction."""

    #: datagrams that reached the relay
    received: int = 0
    #: datagrams handed on (copies included)
    forwarded: int = 0
    #: dropped at random (``loss``)
    lost: int = 0
    #: dropped because they came during an outage
    outage: int = 0
    #: dropped because the relay was full (``max_queue`` in flight, ``max_peers`` clients)
    overflow: int = 0
    #: extra copies made (``duplicate``)
    duplicated: int = 0
    #: held back to arrive late (``reorder``)
    reordered: int = 0
    #: ``time.monotonic_ns()`` of the last datagram handed on (0: none yet)
    last_forward_ns: int = 0

    @property
    def dropped(self) -> int:
        """Every datagram that did not get through, whatever the reason."""
        return self.lost + self.outage + self.overflow


@dataclass
class RelayStats:
    to_server: PathStats = field(default_factory=PathStats)
    to_client: PathStats = field(default_factory=PathStats)

    def of(self, direction: str) -> PathStats:
        return self.to_server if direction == TO_SERVER else self.to_client


class _Direction:
    """One direction's faults and its own random generator."""

    def __init__(self, faults: Faults, seed: int) -> None:
        self.faults = faults
        self.rng = random.Random(seed)

    def fate(self) -> tuple[bool, list[float], bool]:
        """(lost, the delays of the copies to deliver, reordered): five draws, always."""
        f = self.faults
        u_loss, u_dup, u_reo, u_j1, u_j2 = (self.rng.random() for _ in range(5))
        if u_loss < f.loss:
            return True, [], False
        reordered = u_reo < f.reorder
        extra = f.reorder_s if reordered else 0.0

        def delay(u: float) -> float:
            return max(0.0, f.delay_s + (2.0 * u - 1.0) * f.jitter_s) + extra

        delays = [delay(u_j1)]
        if u_dup < f.duplicate:
            delays.append(delay(u_j2))
        return False, delays, reordered


class FaultRelay(UdpService):
    """The faulted link between a client and the server at ``upstream`` (see the module).

    Args:
        upstream: the server's ``(host, port)`` (loopback).
        to_server, to_client: the faults of each direction.
        seed: the random seed (each direction derives its own generator from it).
        host, port: where the client-facing socket binds (port 0: a free one).
        lifetime_s: the relay stops forwarding after this long (real time).
        max_queue: datagrams in flight at most.
        max_peers: clients at most (each gets its own socket towards the server).
    """

    poll_s = None  # non-blocking: the loop waits in select()
    #: longest wait in select() (how soon a stop or a fault change is noticed)
    wake_s = 0.05

    def __init__(self, upstream: tuple[str, int], *, to_server: Faults = Faults(),
                 to_client: Faults = Faults(), seed: int = 0, host: str = "127.0.0.1",
                 port: int = 0, lifetime_s: float = 120.0, max_queue: int = 10_000,
                 max_peers: int = 16) -> None:
        for h in (host, upstream[0]):
            if not is_loopback(h):
                raise ValueError(f"the fault relay works on loopback only, not {h!r}")
        if not (math.isfinite(lifetime_s) and 0 < lifetime_s <= 3600):
            raise ValueError(f"lifetime_s must be 0..3600 s, got {lifetime_s!r}")
        super().__init__(host, port, what="fault relay")
        self.upstream = (upstream[0], int(upstream[1]))
        self.seed = seed
        self.lifetime_s = lifetime_s
        self.max_queue = max_queue
        self.max_peers = max_peers
        self.stats = RelayStats()
        self._lock = threading.Lock()
        self._dirs = {TO_SERVER: _Direction(to_server, seed * 2 + 1),
                      TO_CLIENT: _Direction(to_client, seed * 2 + 2)}
        self._outage: tuple[int, int] = (0, 0)  # [start, end) in monotonic ns
        self._peers: dict[Any, socket.socket] = {}  # client address -> socket to the server
        self._by_sock: dict[socket.socket, Any] = {}  # that socket -> client address
        self._queue: list[tuple[int, int, str, Any, bytes]] = []  # (due, n, dir, dest, data)
        self._n = 0

    # -- control (any thread) ------------------------------------------------------------------
    def set_faults(self, *, to_server: Faults | None = None,
                   to_client: Faults | None = None) -> None:
        """Change the faults of one or both directions from now on (the generators go on)."""
        with self._lock:
            if to_server is not None:
                self._dirs[TO_SERVER].faults = to_server
            if to_client is not None:
                self._dirs[TO_CLIENT].faults = to_client

    def faults(self, direction: str) -> Faults:
        with self._lock:
            return self._dirs[direction].faults

    def outage(self, seconds: float, *, after_s: float = 0.0) -> tuple[int, int]:
        """Cut the link for ``seconds``, starting ``after_s`` from now; returns the window
        ``[start, end)`` in ``time.monotonic_ns()``."""
        if not (math.isfinite(seconds) and 0 <= seconds <= 3600):
            raise ValueError(f"outage must be 0..3600 s, got {seconds!r}")
        start = time.monotonic_ns() + int(after_s * 1e9)
        with self._lock:
            self._outage = (start, start + int(seconds * 1e9))
            return self._outage

    def in_outage(self, t_ns: int | None = None) -> bool:
        t = time.monotonic_ns() if t_ns is None else t_ns
        with self._lock:
            return self._outage[0] <= t < self._outage[1]

    def snapshot(self) -> RelayStats:
        """A copy of the counters, taken under the relay's lock."""
        with self._lock:
            return RelayStats(dataclasses.replace(self.stats.to_server),
                              dataclasses.replace(self.stats.to_client))

    # -- the loop ----------------------------------------------------------------------------
    def _before_close(self, sock: socket.socket) -> None:
        for s in list(self._by_sock):
            s.close()
        self._by_sock.clear()
        self._peers.clear()

    def _peer_socket(self, addr: Any) -> socket.socket | None:
        s = self._peers.get(addr)
        if s is None:
            if len(self._peers) >= self.max_peers:
                return None
            s = udp_socket(self.upstream[0])
            s.bind((self.upstream[0], 0))
            s.connect(self.upstream)
            s.setblocking(False)
            self._peers[addr] = s
            self._by_sock[s] = addr
        return s

    def _arrive(self, direction: str, dest: Any, data: bytes, now: int) -> None:
        """One datagram reached the relay: decide its fate and queue its copies."""
        with self._lock:
            st = self.stats.of(direction)
            st.received += 1
            lost, delays, reordered = self._dirs[direction].fate()
            if self._outage[0] <= now < self._outage[1]:
                st.outage += 1
                return
            if lost:
                st.lost += 1
                return
            if len(self._queue) + len(delays) > self.max_queue:
                st.overflow += 1
                return
            st.duplicated += len(delays) - 1
            st.reordered += int(reordered)
            for d in delays:
                self._n += 1
                heapq.heappush(self._queue, (now + int(d * 1e9), self._n, direction, dest, data))

    def _deliver_due(self, now: int) -> None:
        assert self._sock is not None
        while True:
            with self._lock:
                if not self._queue or self._queue[0][0] > now:
                    return
                _, _, direction, dest, data = heapq.heappop(self._queue)
            try:
                if direction == TO_SERVER:
                    dest.send(data)
                else:
                    self._sock.sendto(data, dest)
            except OSError:  # the far side is not listening (yet): as on a real network
                continue
            with self._lock:
                st = self.stats.of(direction)
                st.forwarded += 1
                st.last_forward_ns = time.monotonic_ns()

    def _drain(self, sock: socket.socket, now: int) -> None:
        """Every datagram waiting on ``sock``."""
        while True:
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP refused from an earlier send, a closed socket
                return
            if sock is self._sock:
                peer = self._peer_socket(addr)
                if peer is None:
                    with self._lock:
                        self.stats.to_server.received += 1
                        self.stats.to_server.overflow += 1
                    continue
                self._arrive(TO_SERVER, peer, data, now)
            else:
                client = self._by_sock.get(sock)
                if client is not None:
                    self._arrive(TO_CLIENT, client, data, now)

    def _serve(self) -> None:
        assert self._sock is not None
        _no_timer_slack()
        end = time.monotonic_ns() + int(self.lifetime_s * 1e9)
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if now >= end:
                return
            self._deliver_due(now)
            with self._lock:
                due = self._queue[0][0] if self._queue else None
            wait_ns = int(self.wake_s * 1e9) if due is None else max(0, due - now)
            wait = min(wait_ns / 1e9, self.wake_s)
            try:
                ready, _, _ = select.select([self._sock, *self._by_sock], [], [], wait)
            except (OSError, ValueError):  # a socket closed under us: stopping
                return
            now = time.monotonic_ns()
            for s in ready:
                self._drain(s, now)


def youbot_pc_clock(offset_ns: int) -> DriftingClock:
    """The youBot PC's clock: this machine's realtime clock ``offset_ns`` ahead, named
    ``remote`` (its :meth:`~DriftingClock.from_base` is the truth to compare offsets with)."""
    return DriftingClock(RealtimeClock(), offset_ns=offset_ns, name=REMOTE)


def _no_timer_slack() -> None:
    """Wake this thread on time: Linux lets a sleeping thread's timer fire up to 50 us late
    (its timer slack), and only the delayed datagrams wait on a timer, which would add a
    one-sided delay of its own. Best effort: nothing happens where ``prctl`` is missing."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK, 1 ns
    except (OSError, AttributeError):
        pass


def netem_on_loopback() -> str | None:
    """``None`` when the netem qdisc can be put on a private loopback here (an unprivileged
    user and network namespace), else why not."""
    unshare, tc, ip = (shutil.which(n) for n in ("unshare", "tc", "ip"))
    if not (unshare and tc and ip):
        return "unshare, tc or ip is not installed"
    try:
        r = subprocess.run([unshare, "-rn", "sh", "-c",
                            f"{ip} link set lo up && {tc} qdisc add dev lo root netem delay 1ms"],
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"cannot make a network namespace: {err}"
    if r.returncode != 0:
        return (r.stderr.strip().splitlines() or ["tc netem failed"])[-1]
    return None


class FaultedYoubotPc:
    """The youBot PC behind the fault relay: a :class:`ShimServer` streaming ``base`` (and
    ``arm``) with the key, and the NTP responder, both on ``clock`` (the youBot PC's, which the
    base stamps on too: :func:`youbot_pc_clock`); each port behind its own relay with the same
    faults.

    Use as a context manager; point the Jetson's ``shim`` plugins at :attr:`shim_address` and
    ``timesync.remote`` at :attr:`ntp_address`. :meth:`outage` cuts both at once.
    """

    def __init__(self, base: BaseDriver | None, arm: ArmDriver | None = None, *, clock: Clock,
                 key: bytes, faults: Faults = Faults(), seed: int = 0,
                 rate_hz: float = 100.0, allow_commands: bool = False) -> None:
        from youbotloc.drivers.shim import ShimServer
        from youbotloc.timesync.server import NtpServer

        self.clock = clock
        self.shim = ShimServer(base, arm, clock=clock, key=key, port=0, rate_hz=rate_hz,
                               allow_commands=allow_commands)
        self.ntp = NtpServer(self.clock, port=0)
        self.faults, self.seed = faults, seed
        self.relays: list[FaultRelay] = []

    def __enter__(self) -> FaultedYoubotPc:
        try:
            for i, srv in enumerate((self.shim, self.ntp)):
                srv.start()
                self.relays.append(FaultRelay(srv.address, to_server=self.faults,
                                              to_client=self.faults,
                                              seed=self.seed * 10 + i).start())
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for r in self.relays:
            r.stop()
        self.shim.stop()
        self.ntp.stop()

    @property
    def shim_address(self) -> tuple[str, int]:
        return self.relays[0].address

    @property
    def ntp_address(self) -> tuple[str, int]:
        return self.relays[1].address

    def outage(self, seconds: float, *, after_s: float = 0.0) -> tuple[int, int]:
        """Cut the shim and NTP links together; the window in ``time.monotonic_ns()``."""
        window = (0, 0)
        for r in self.relays:
            window = r.outage(seconds, after_s=after_s)
        return window
