"""Arm kinematics, the camera's pose on the gripper, joint limits and the ``arm-pose`` logic."""
