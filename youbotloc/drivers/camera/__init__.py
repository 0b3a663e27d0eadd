"""Cameras: the shared capture machinery (:mod:`.base`), the ZED over V4L2 (:mod:`.v4l2`), the
ZED's modes and calibration (:mod:`.zed`), V4L2 device discovery (:mod:`.discovery`) and the
camera's doctor checks (:mod:`.doctor`). File replay reads the session format and lives with it
in :mod:`youbotloc.record.replay`.
"""
