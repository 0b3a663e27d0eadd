"""The simulated youBot PC answering SNTP: a transport for :mod:`youbotloc.timesync`.

``exchange`` plays the network and the server: it waits the one-way delay (plus jitter) on the
host clock, stamps receive (t2) and transmit (t3) on the remote clock, waits the return delay and
hands back the reply built by :func:`youbotloc.timesync.sntp.build_reply`. With a virtual host
clock the waits are virtual, so a burst of exchanges costs no real time.
"""

from __future__ import annotations

import logging
from typing import Protocol

import numpy as np

from youbotloc.clock import Clock, DriftingClock, s_to_ns
from youbotloc.config.sim import SimConfig
from youbotloc.timesync.sntp import build_reply

log = logging.getLogger(__name__)

#: time the simulated server holds a request before answering
SERVER_HOLD_NS = 30_000
#: stratum the simulated youBot PC reports (synchronised to something upstream)
STRATUM = 3


class NtpPeer(Protocol):
    """What the transport needs of the world (:class:`youbotloc.sim.world.SimWorld`): the host
    clock, the youBot PC's clock and the network settings."""

    clock: Clock
    remote_clock: DriftingClock
    sim: SimConfig


class SimNtpTransport:
    """SNTP over the simulated network to the simulated youBot PC.

    Args:
        world: the world whose remote clock answers.
        rng: draws the network jitter.
    """

    name = "sim"

    def __init__(self, world: NtpPeer, rng: np.random.Generator) -> None:
        self.world = world
        self.rng = rng
        self.exchanges = 0

    def _one_way_ns(self) -> int:
        sim = self.world.sim
        jitter = abs(float(self.rng.normal(0.0, sim.network_jitter_ms))) if sim.network_jitter_ms \
            else 0.0
        return s_to_ns((sim.network_delay_ms + jitter) / 1000.0)

    def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
        """Send ``request`` to the simulated youBot PC; its reply, or ``None`` after
        ``timeout_s`` (host clock) if the round trip would take longer.

        Raises:
            youbotloc.timesync.errors.BadReplyError: ``request`` is not a client request.
        """
        clock = self.world.clock
        remote = self.world.remote_clock
        t_send = clock.now_ns()
        deadline = t_send + s_to_ns(timeout_s)
        there, back = self._one_way_ns(), self._one_way_ns()
        if t_send + there + SERVER_HOLD_NS + back > deadline:
            clock.sleep_until_ns(deadline)
            return None
        clock.sleep_until_ns(t_send + there)
        t_arrive = clock.now_ns()
        t2 = remote.from_base(t_arrive)
        t3 = remote.from_base(t_arrive + SERVER_HOLD_NS)
        reply = build_reply(request, t2, t3, stratum=STRATUM)
        clock.sleep_until_ns(t_arrive + SERVER_HOLD_NS + back)
        self.exchanges += 1
        return reply
