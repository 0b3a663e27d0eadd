"""Deprecated import path of the youBot base drivers; warns once, when first imported.

The wheel-base framework (:class:`WheelBase`, :class:`RawWheels`, :class:`WheelBaseConfig`)
is :mod:`youbotloc.drivers.wheelbase`; the backends are :mod:`youbotloc.drivers.tmcl_base`
and :mod:`youbotloc.drivers.ethercat_base`. This module only re-exports them, so that a
third-party plugin or entry point naming ``youbotloc.drivers.base:...`` keeps working.
"""

from __future__ import annotations

import warnings

from youbotloc.drivers.ethercat_base import EthercatBase, EthercatBaseConfig
from youbotloc.drivers.tmcl_base import (
    TmclBase,
    TmclCanBase,
    TmclCanBaseConfig,
    TmclSerialBase,
    TmclSerialBaseConfig,
    TmclWheelParams,
)
from youbotloc.drivers.wheelbase import (
    BaseStats,
    Quad,
    QuadF,
    RawWheels,
    WheelBase,
    WheelBaseConfig,
    WheelParams,
    quad,
)

__all__ = [
    "BaseStats", "EthercatBase", "EthercatBaseConfig", "Quad", "QuadF", "RawWheels", "TmclBase",
    "TmclCanBase", "TmclCanBaseConfig", "TmclSerialBase", "TmclSerialBaseConfig",
    "TmclWheelParams", "WheelBase", "WheelBaseConfig", "WheelParams", "quad",
]

warnings.warn("youbotloc.drivers.base is deprecated: import WheelBase from "
              "youbotloc.drivers.wheelbase, the TMCL bases from youbotloc.drivers.tmcl_base "
              "and EthercatBase from youbotloc.drivers.ethercat_base",
              DeprecationWarning, stacklevel=2)
