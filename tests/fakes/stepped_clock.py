"""A realtime clock that a test can step, as NTP (or an operator) steps CLOCK_REALTIME."""

from __future__ import annotations

import threading
import time

from youbotloc.clock import NS_PER_S, REMOTE, Clock


class SteppedRealtimeClock(Clock):
    """``CLOCK_REALTIME`` plus an offset that :meth:`step` moves by any amount, backwards too.

    Not virtual: time passes by itself, so drivers treat it like the shim's
    ``RealtimeClock(name=REMOTE)``. Sleeping on it, like sleeping on the real one, lasts
    longer by the size of any backward step taken meanwhile.
    """

    def __init__(self, name: str = REMOTE) -> None:
        self.name = name
        self._offset_ns = 0
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        with self._lock:
            return time.clock_gettime_ns(time.CLOCK_REALTIME) + self._offset_ns

    def step(self, dt_ns: int) -> None:
        with self._lock:
            self._offset_ns += int(dt_ns)

    def sleep_until_ns(self, t_ns: int) -> None:
        while (remaining := t_ns - self.now_ns()) > 0:
            time.sleep(min(remaining / NS_PER_S, 0.01))
