"""Datasets: built from sessions (:mod:`.build`), imported from image sequences
(:mod:`.importer`), read by training and the map (:mod:`.format`).

The bounds of ``dataset import``'s settings live with them, in
:mod:`youbotloc.config.dataset`; they are named here too for older callers.
"""

from youbotloc.config.dataset import MAX_DT_S, MAX_FPS, MIN_FPS

__all__ = ["MAX_DT_S", "MAX_FPS", "MIN_FPS"]
