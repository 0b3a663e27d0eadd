"""An in-process NTP server reached through the Transport protocol, on virtual clocks.

Each exchange advances the host VirtualClock by the one-way delays, and stamps receive/transmit on
a DriftingClock over it (the remote youBot PC), building the reply with the real codec. A script
of actions makes replies go missing, late, stale, or refused.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from youbotloc.clock import DriftingClock, VirtualClock
from youbotloc.timesync import sntp

EPOCH_NS = 1_797_000_000 * 10 ** 9  # a realistic Unix time for the virtual host clock


@dataclass
class Step:
    """What the fake does for one exchange."""

    action: str = "ok"  # ok | drop | kod | unsync | stale | garbage
    out_ns: int = 100_000
    back_ns: int = 100_000
    hold_ns: int = 20_000


@dataclass
class FakeNtpTransport:
    host: VirtualClock
    remote: DriftingClock
    script: list[Step] = field(default_factory=list)
    default: Step = field(default_factory=Step)
    name: str = "fake:123"
    calls: int = 0

    def queue(self, steps: Iterable[Step]) -> None:
        self.script.extend(steps)

    def exchange(self, request: bytes, timeout_s: float) -> bytes | None:
        self.calls += 1
        step = self.script.pop(0) if self.script else self.default
        if step.action == "drop":
            self.host.advance(int(timeout_s * 1e9))
            return None
        if step.action == "garbage":
            return b"\x00" * 7
        self.host.advance(step.out_ns)
        t2 = self.remote.now_ns()
        self.host.advance(step.hold_ns)
        t3 = self.remote.now_ns()
        self.host.advance(step.back_ns)
        if step.action == "kod":
            return sntp.build_reply(request, t2, t3, stratum=0, ref_id=b"RATE")
        if step.action == "unsync":
            return sntp.build_reply(request, t2, t3, stratum=16)
        if step.action == "stale":
            old = sntp.build_request(self.host.now_ns() - 10 ** 9)
            return sntp.build_reply(old, t2, t3)
        return sntp.build_reply(request, t2, t3, stratum=8)


def make(offset_ns: int = 0, drift_ppm: float = 0.0) -> tuple[VirtualClock, DriftingClock,
                                                               FakeNtpTransport]:
    host = VirtualClock(EPOCH_NS, name="host_mono")
    remote = DriftingClock(host, offset_ns=offset_ns, drift_ppm=drift_ppm)
    return host, remote, FakeNtpTransport(host, remote)
