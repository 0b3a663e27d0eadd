"""SIGTERM / SIGINT to a stop event: the one implementation every long-running command uses;
and SIGTERM as an interrupt for commands that do one job and end
(:func:`terminate_as_interrupt`)."""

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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C raises :class:`KeyboardInterrupt`, so
    that every cleanup on the way out runs (a staged dataset folder is removed, an atomic
    write leaves no temporary file) instead of the process dying where it stood."""


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """For the block, SIGTERM raises :class:`Terminated` in the main thread (commands that
    stop on an event install :func:`stop_on_signals` inside it, which takes precedence)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        raise Terminated(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
