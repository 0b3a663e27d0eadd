"""Deprecated import path of the youBot arm drivers; warns once, when first imported.

The joint-arm framework (:class:`JointArm`, :class:`RawJoints`, :class:`ArmJointsConfig`) is
:mod:`youbotloc.drivers.jointarm`; the backends are :mod:`youbotloc.drivers.tmcl_arm` and
:mod:`youbotloc.drivers.ethercat_arm`. This module only re-exports them, so that a
third-party plugin or entry point naming ``youbotloc.drivers.arm:...`` keeps working.
"""

from __future__ import annotations

import warnings

from youbotloc.drivers.ethercat_arm import EthercatArm, EthercatArmConfig
from youbotloc.drivers.jointarm import ArmJointsConfig, ArmParams, JointArm, RawJoints
from youbotloc.drivers.tmcl_arm import (
    TmclArm,
    TmclArmJointsConfig,
    TmclCanArm,
    TmclCanArmConfig,
    TmclSerialArm,
    TmclSerialArmConfig,
)

__all__ = [
    "ArmJointsConfig", "ArmParams", "EthercatArm", "EthercatArmConfig", "JointArm", "RawJoints",
    "TmclArm", "TmclArmJointsConfig", "TmclCanArm", "TmclCanArmConfig", "TmclSerialArm",
    "TmclSerialArmConfig",
]

warnings.warn("youbotloc.drivers.arm is deprecated: import JointArm from "
              "youbotloc.drivers.jointarm, the TMCL arms from youbotloc.drivers.tmcl_arm "
              "and EthercatArm from youbotloc.drivers.ethercat_arm",
              DeprecationWarning, stacklevel=2)
