"""The youBot's own facts, with no I/O: wheel geometry and mecanum kinematics
(:mod:`~youbotloc.youbot.mecanum`), joint gear ratios, tick limits and joint limits
(:mod:`~youbotloc.youbot.limits`), the motor controllers' units, int32 counters and error
flags (:mod:`~youbotloc.youbot.motors`) and the arm's forward kinematics with the camera mount
(:mod:`~youbotloc.youbot.kinematics`).

Part of the core: it imports nothing of the package but the types, errors and config.
"""
