"""Shared set-up for the sim plugin tests: a context on a virtual clock, driving the base."""

from __future__ import annotations

import math
from typing import cast

from youbotloc import registry
from youbotloc.clock import Rate, VirtualClock
from youbotloc.config import loads_config
from youbotloc.registry import DeviceContext
from youbotloc.sim.base import SimBase
from youbotloc.sim.world import SIM_EPOCH_NS, SimWorld
from youbotloc.types import BaseSample

SMALL_CAM = {"scale": 0.25}


def make(yaml: str = "", **sim: object) -> DeviceContext:
    text = yaml
    if sim:
        text += "sim:\n" + "".join(f"  {k}: {v}\n" for k, v in sim.items())
    cfg = loads_config(text or "{}\n")
    return DeviceContext(cfg, VirtualClock(SIM_EPOCH_NS))


def vclock(on: DeviceContext | SimWorld) -> VirtualClock:
    """The virtual clock a context from :func:`make` (or a test's world) runs on."""
    assert isinstance(on.clock, VirtualClock), on.clock
    return on.clock


def drive(ctx: DeviceContext, seconds: float, hz: float = 50.0
          ) -> tuple[SimBase, list[BaseSample]]:
    base = cast(SimBase, registry.create("base", ctx.config.base, ctx))
    rate = Rate(ctx.clock, hz)
    out = [base.read()]
    for _ in range(int(seconds * hz)):
        rate.sleep()
        out.append(base.read())
    return base, out


def err(s: BaseSample) -> tuple[float, float]:
    o, g = s.odometry, s.ground_truth
    assert g is not None, "the sim base stamps every sample with its ground truth"
    return math.hypot(o.x - g.x, o.y - g.y), abs(math.remainder(o.yaw - g.yaw, 2 * math.pi))
