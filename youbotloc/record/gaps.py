"""The session's camera gap records (``gap`` / ``gap_end`` in ``events.jsonl``), from one source.

Which one a camera gets is what it declares, :attr:`Camera.reports_events
<youbotloc.interfaces.Camera.reports_events>`; nobody asks the camera object what it has.

* A camera that reports its own events (every
  :class:`~youbotloc.drivers.camera.base.ThreadedCamera`, so V4L2, ZED and replay) is the
  source: its ``disconnected`` event (:meth:`~youbotloc.interfaces.Camera.pop_events`) opens
  the gap, and the first frame after the reconnect, which carries ``meta["gap_before_ns"]``
  (the time since the last frame before the loss), closes it with that exact length. The
  recorder keeps no timer of its own for such a camera.
* A camera plugin that reports nothing (a third-party :class:`~youbotloc.interfaces.Camera`
  that keeps the interface's defaults: ``reports_events = False``, ``pop_events()`` empty)
  gets the fallback: a ``gap`` when no frame came for :data:`FALLBACK_TIMEOUT_S`, a
  ``gap_end`` when one comes again, ``gap_s`` measured from the ``gap`` event.

Each record says which applied in ``source`` (``camera`` or ``recorder``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from youbotloc.clock import NS_PER_S, Clock
from youbotloc.types import Frame

#: seconds without a frame before the fallback notes a gap (the camera loop's wait)
FALLBACK_TIMEOUT_S = 1.0


class CameraGaps:
    """Turns what the camera tells (or, for a camera that tells nothing, the recorder's own
    wait) into ``gap``/``gap_end`` events.

    Args:
        reports_events: the camera's :attr:`~youbotloc.interfaces.Camera.reports_events`
            (see the module).
        clock: the recorder's clock (the fallback's gap length).
        event: the recorder's event writer, ``event(kind, message, **extra)``.
    """

    def __init__(self, reports_events: bool, clock: Clock,
                 event: Callable[..., Any]) -> None:
        self.from_camera = reports_events
        self.clock = clock
        self.event = event
        self._open_since: int | None = None
        #: gaps closed so far
        self.closed = 0

    @property
    def source(self) -> str:
        """``camera`` or ``recorder``: where the gap records come from."""
        return "camera" if self.from_camera else "recorder"

    def camera_event(self, kind: str, t_ns: int, detail: str) -> None:
        """One of the camera's own events (a camera that reports them)."""
        if not self.from_camera or kind != "disconnected" or self._open_since is not None:
            return
        self._open_since = t_ns
        self.event("gap", f"no camera frames: the camera is disconnected ({detail})",
                   source="camera", camera_t_ns=t_ns)

    def no_frame(self) -> None:
        """The camera loop waited :data:`FALLBACK_TIMEOUT_S` and got no frame."""
        if self.from_camera or self._open_since is not None:
            return
        self._open_since = self.clock.now_ns()
        self.event("gap", f"no camera frame for {FALLBACK_TIMEOUT_S:g} s", source="recorder")

    def frame(self, f: Frame) -> None:
        """A frame came."""
        if self.from_camera:
            gap = f.meta.get("gap_before_ns")
            if not isinstance(gap, int):
                return
            self._open_since = None
            self.closed += 1
            self.event("gap_end", "camera frames again", gap_s=gap / NS_PER_S,
                       source="camera", camera_t_ns=f.t_ns)
            return
        if self._open_since is not None:
            self.event("gap_end", "camera frames again",
                       gap_s=(self.clock.now_ns() - self._open_since) / NS_PER_S,
                       source="recorder")
            self._open_since = None
            self.closed += 1
