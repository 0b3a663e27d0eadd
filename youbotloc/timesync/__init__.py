"""Clock sync between the Jetson (``host_mono``) and the youBot PC (``remote``).

* :mod:`~youbotloc.timesync.sntp`: the SNTP packet codec (pure).
* :mod:`~youbotloc.timesync.client`: :class:`~youbotloc.timesync.client.SntpClient` and
  :class:`~youbotloc.timesync.client.Measurement`; :mod:`~youbotloc.timesync.transport`: UDP
  and the configured transport.
* :mod:`~youbotloc.timesync.model`: :class:`~youbotloc.timesync.model.ClockModel` (robust offset
  and drift fit, remote -> ``host_mono``) and the ``clock.jsonl`` log.
* :mod:`~youbotloc.timesync.monitor`: periodic measurements in a thread.
* :mod:`~youbotloc.timesync.server`: a minimal NTP server (the shim runs it on the youBot PC).
* :mod:`~youbotloc.timesync.chrony`: the local chronyd's view (``chronyc -c``).
* :mod:`~youbotloc.timesync.check`, :mod:`~youbotloc.timesync.doctor`: ``timesync check`` and
  ``doctor``.

Nothing is imported here, so ``import youbotloc.timesync.sntp`` stays light.
"""
