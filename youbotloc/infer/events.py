"""The run's ``events.jsonl`` (``runtime.events``, ``run --events FILE``).

The run's parts tag the warnings that are events (``log.warning(..., extra=event(kind, ...))``,
:mod:`youbotloc.writers`); while a run lasts, :func:`open_run_events` hangs an
:class:`~youbotloc.writers.EventLogHandler` on the package's logger, so every such line also
lands in the file, between the run's ``start`` and ``stop`` (and ``error``). The camera's own
events (losses, reconnects, stamp fallbacks) are logged by :func:`log_camera_events` as
``camera_<kind>``, as the recorder writes them into a session.
"""

from __future__ import annotations

import logging
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from youbotloc.clock import Clock
from youbotloc.infer.summary import RunSummary
from youbotloc.interfaces import Camera
from youbotloc.writers import EventLogHandler, event

log = logging.getLogger(__name__)


def open_run_events(stack: ExitStack, path: Path, clock: Clock, summary: RunSummary,
                    start: str, **start_fields: Any) -> EventLogHandler:
    """Append the run's events to ``path`` until ``stack`` closes: ``start`` now (message and
    fields), every tagged log line of the package meanwhile (INFO and above: a quieter
    ``youbotloc`` logger is set to INFO while the run lasts), then ``error`` if the run raised
    and ``stop`` with its reason and counts from ``summary``."""
    h = EventLogHandler(path, clock)
    lg = logging.getLogger("youbotloc")
    stack.callback(h.close)
    lg.addHandler(h)
    stack.callback(lg.removeHandler, h)
    if lg.getEffectiveLevel() > logging.INFO:  # a library caller's quieter log: the events
        stack.callback(lg.setLevel, lg.level)   # at INFO (a return, a reconnect) still count
        lg.setLevel(logging.INFO)

    def stopped(_type: object, err: BaseException | None, _tb: object) -> None:
        if err is not None:
            h.note("error", f"the run failed: {type(err).__name__}: {err}",
                   error=type(err).__name__)
        h.note("stop", f"the run stopped: {summary.stop_reason or 'error'}",
               reason=summary.stop_reason, poses=summary.poses, fused=summary.fused,
               odometry_gaps=summary.odometry_gaps)

    stack.push(stopped)
    h.note("start", start, **start_fields)
    return h


def log_camera_events(camera: Camera) -> None:
    """The camera's events since the last call into the log (and so the events file): a loss as
    a warning, the rest as info."""
    for ev in camera.pop_events():
        kind, message, extra = ev.as_event()
        log.log(logging.WARNING if ev.is_loss else logging.INFO, "camera: %s", message,
                extra=event(kind, **extra))
