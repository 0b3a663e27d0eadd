"""Evaluation, above the model and the map: ``youbotloc evaluate`` and ``map localize``.

* :mod:`~youbotloc.evaluate.metrics`: error statistics and the thumbnail lookup baseline.
* :mod:`~youbotloc.evaluate.map`: localizing dataset rows with a map and scoring the fixes.
* :mod:`~youbotloc.evaluate.model`: a model file on a dataset's test rows (with ``--map``, the
  geometric localizer and the fusion beside it).
* :mod:`~youbotloc.evaluate.report`: ``report.json``, ``predictions.csv``, the plots and the
  terminal lines.
* :mod:`~youbotloc.evaluate.views`: ``evaluation.mcap``, the evaluation frame by frame on the
  Foxglove views' topics (:mod:`youbotloc.views`).

This package imports the model (:mod:`youbotloc.model`), the map (:mod:`youbotloc.localize`)
and the views, none of which imports it; only the CLI and the demo import it.
"""
