"""SIGTERM / SIGINT to a stop event: the one implementation every long-running command uses."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType

log = logging.getLogger(__name__)


@contextmanager
def stop_on_signals(stop_event: threading.Event,
                    signums: Sequence[int] = (signal.SIGTERM, signal.SIGINT)) -> Iterator[None]:
    """Turn SIGTERM/SIGINT into ``stop_event.set()`` for the block (main thread only).

    The handlers are installed even where the signal was inherited as ignored (a service
    manager or ``nohup`` starting the process), so ``kill -INT`` still stops it. A second
    SIGINT while stopping raises :class:`KeyboardInterrupt` as usual.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        if stop_event.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        log.info("%s: stopping", signal.Signals(signum).name)
        stop_event.set()

    old = {n: signal.signal(n, handler) for n in signums}
    try:
        yield
    finally:
        for n, h in old.items():
            signal.signal(n, h)
