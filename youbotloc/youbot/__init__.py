"""The youBot's own facts, with no I/O: wheel geometry and mecanum kinematics
(:mod:`~youbotloc.youbot.mecanum`), joint limits (:mod:`~youbotloc.youbot.limits`) and the
arm's forward kinematics with the camera mount (:mod:`~youbotloc.youbot.kinematics`).

Part of the core: it imports nothing of the package but the types, errors and config.
"""
