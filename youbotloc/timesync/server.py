"""A minimal NTP server: answers SNTP client requests with a clock's time, in a thread.

The youBot PC shim runs one so that a set-up without an NTP daemon still gets its clock
measured. It serves its clock as it is (``local stratum`` style); it does not discipline it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from youbotloc.clock import Clock, RealtimeClock
from youbotloc.errors import ProtocolError
from youbotloc.timesync import sntp
from youbotloc.udp import UdpService

log = logging.getLogger(__name__)


@dataclass
class ServerStats:
    """Counters of an :class:`NtpServer`."""

    replies: int = 0
    bad: int = 0


class NtpServer(UdpService):
    """UDP NTP responder.

    Args:
        clock: the Unix-epoch clock to serve (default the host realtime clock).
        host: address to bind (loopback by default: bind the youBot PC's LAN address on purpose).
        port: UDP port; 0 picks a free one (see :attr:`address`). 123 needs root or
            ``CAP_NET_BIND_SERVICE``.
        stratum: the stratum announced (1..15).
        ref_id: the reference ID announced (chrony's local ``127.127.1.1`` by default).
    """

    poll_s = 0.2  # how often the thread checks for stop

    def __init__(self, clock: Clock | None = None, host: str = "127.0.0.1",
                 port: int = sntp.NTP_PORT, stratum: int = 8, *,
                 ref_id: bytes = sntp.LOCAL_REF_ID) -> None:
        if not 1 <= stratum <= 15:
            raise ValueError("stratum must be 1..15 for a server that answers")
        super().__init__(host, port, what="NTP server")
        self.clock = clock or RealtimeClock()
        self.stratum = stratum
        self.ref_id = ref_id
        self.stats = ServerStats()

    def start(self) -> NtpServer:
        """Bind and start answering.

        Raises:
            DeviceIOError: the address cannot be bound (in use, no permission for port 123).
        """
        super().start()
        log.info("NTP server on %s:%d (stratum %d)", *self.address, self.stratum)
        return self

    def handle(self, request: bytes, t2_unix_ns: int) -> bytes | None:
        """The reply to one datagram received at ``t2_unix_ns`` (``None``: not a client request)."""
        try:
            return sntp.build_reply(request, t2_unix_ns, self.clock.now_ns(),
                                    stratum=self.stratum, ref_id=self.ref_id)
        except (ProtocolError, ValueError):
            self.stats.bad += 1
            return None

    def _serve(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            t2 = self.clock.now_ns()
            reply = self.handle(data, t2)
            if reply is None:
                continue
            self.stats.replies += 1
            try:
                sock.sendto(reply, addr)
            except OSError as err:
                self.stats.replies -= 1
                log.debug("NTP reply to %s failed: %s", addr, err)
