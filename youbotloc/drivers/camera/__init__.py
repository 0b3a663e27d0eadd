"""Cameras: the shared capture machinery every camera plugin is built on (:mod:`.base`:
``ThreadedCamera``), the ZED over V4L2 (:mod:`.v4l2`, plugin ``v4l2``), the ZED's modes and
calibration (:mod:`.zed`), V4L2 device discovery (:mod:`.discovery`) and the doctor's camera
provider plus the V4L2 plugin's checks (:mod:`.doctor`). File replay reads the session format
and lives with it (:mod:`youbotloc.record.replay`, plugin ``replay``); the simulated ZED is
:mod:`youbotloc.sim.camera` (plugin ``sim``).
"""
