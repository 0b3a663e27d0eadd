"""Datasets: built from sessions (:mod:`.build`), imported from image sequences
(:mod:`.importer`), read by training and the map (:mod:`.format`).

The bounds below are shared by ``dataset import`` and its flags (kept here, free of heavy
imports, so the command line can name them when its parser is built).
"""

#: the slowest and fastest frame rate ``--fps`` may give (frames timed by their name order):
#: 100 s per frame to 10 kHz; a rate of 1e-300 would put the second frame past the int64
#: nanosecond range
MIN_FPS = 0.01
MAX_FPS = 10_000.0
#: the largest frame-to-pose (and frame-to-depth) time difference ``--max-dt`` takes, seconds
MAX_DT_S = 3600.0
