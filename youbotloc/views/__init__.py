"""Foxglove views of a run, live and recorded, on one table of topics.

* :mod:`~youbotloc.views.topics`: the topics (names, schemas, frame ids) every view uses; no
  SDK needed to read it.
* :mod:`~youbotloc.views.convert`: the project's types (poses, fixes, the map) to Foxglove
  schema messages.
* :mod:`~youbotloc.views.writer`: :class:`~youbotloc.views.writer.LiveViewer` (a Foxglove
  WebSocket server) and :class:`~youbotloc.views.writer.McapViews` (one MCAP file, written
  atomically), both a :class:`~youbotloc.infer.observer.RunObserver` of the runtime.

``foxglove-sdk`` is the ``viewer`` extra: :func:`~youbotloc.views.topics.sdk_problem` says
whether it is installed; the runtime itself never imports this package.
"""
