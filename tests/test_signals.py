"""youbotloc.signals: SIGTERM as an interrupt for commands that do one job and end."""

from __future__ import annotations

import os
import signal

import pytest

from youbotloc.signals import Terminated, terminate_as_interrupt


def test_sigterm_raises_terminated_in_the_block_and_only_there() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated), terminate_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)  # delivered to this (main) thread at once
    assert signal.getsignal(signal.SIGTERM) == before
    assert issubclass(Terminated, KeyboardInterrupt)  # every cleanup for Ctrl-C runs for it
