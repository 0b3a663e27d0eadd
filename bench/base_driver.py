"""Base driver throughput over the fake TMCL modules (pty and virtual CAN) and odometry cost.

    python bench/base_driver.py [--seconds 2]

For each transport it measures, in the same run:
  * the raw TMCL round-trip rate (GAP 1 to one module, back to back);
  * the base driver's unthrottled read rate (one read = 8 round trips: GAP 1 and GAP 3 for four
    wheels) and its ratio to raw / 8, i.e. the driver's overhead over the transport;
  * the rate achieved when asked for rate_hz = 100 and 200 on the host clock.
Then the odometry cost per sample: mecanum.OdometryIntegrator.update alone, and the whole
per-sample processing of WheelBase (unwrap, conversion, kinematics, integration, flags).
"""

from __future__ import annotations

import argparse
import sys
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import rate
from tests.fakes.tmcl_module import (
    CanTmclServer,
    PtyTmclServer,
    ScriptedBaseMotion,
    youbot_base_modules,
)
from youbotloc.clock import MonotonicClock
from youbotloc.config import PluginSpec
from youbotloc.drivers.tmcl import AxisParam, Command
from youbotloc.drivers.wheelbase import RawWheels
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot.mecanum import OdometryIntegrator


def bench_transport(name: str, spec: PluginSpec, seconds: float) -> dict[str, float]:
    base = create("base", spec, DeviceContext(clock=MonotonicClock()))
    with base:
        t = base.transport  # type: ignore[attr-defined]
        raw = rate(lambda: t.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0), seconds)
        reads = rate(base.read, seconds)
        achieved = {}
        for hz in (100.0, 200.0):
            n = max(10, int(hz * seconds / 2))
            t0 = time.perf_counter()
            for _ in base.samples(count=n, rate_hz=hz):
                pass
            achieved[hz] = n / (time.perf_counter() - t0)
    print(f"{name:>6}: raw round trips {raw:8.0f}/s | driver reads {reads:7.1f}/s "
          f"= {reads * 8 / raw:5.2f} x raw/8 | at 100 Hz: {achieved[100.0]:6.1f} Hz, "
          f"at 200 Hz: {achieved[200.0]:6.1f} Hz")
    return {"raw": raw, "reads": reads}


def bench_odometry(n: int) -> None:
    odo = OdometryIntegrator()
    angles = [(i * 1e-3, i * 2e-3, -i * 1e-3, i * 3e-3) for i in range(n)]
    t0 = time.perf_counter()
    for a in angles:
        odo.update(a)
    t_int = (time.perf_counter() - t0) / n
    from youbotloc.drivers.wheelbase import WheelBase, WheelBaseConfig
    wb = WheelBase(WheelBaseConfig(), DeviceContext(clock=MonotonicClock()))
    raws = [RawWheels((i * 40, i * 41, -i * 39, i * 40), (100, 101, -99, 100)) for i in range(n)]
    t0 = time.perf_counter()
    for i, r in enumerate(raws):
        wb._process(r, i)
    t_all = (time.perf_counter() - t0) / n
    print(f"odometry: integrator {t_int * 1e6:6.2f} us/sample | full per-sample processing "
          f"{t_all * 1e6:6.2f} us/sample = {t_all / t_int:4.1f} x integrator; at 1 kHz that is "
          f"{t_all * 1e3 * 100:4.2f} % of one core")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per measurement (2)")
    args = ap.parse_args()
    motion = ScriptedBaseMotion([(3600.0, 0.2, 0.0, 0.1)], t0=time.monotonic())
    bus = youbot_base_modules(motion)
    with PtyTmclServer(bus) as srv:
        bench_transport("pty", PluginSpec("tmcl_serial", {"transport": {
            "port": srv.port, "baudrate": 115200}}), args.seconds)
    ch = f"bench-{uuid.uuid4().hex[:6]}"
    with CanTmclServer(bus, ch):
        bench_transport("vcan", PluginSpec("tmcl_can", {"transport": {
            "interface": "virtual", "channel": ch}}), args.seconds)
    bench_odometry(20_000)
    print("note: fakes answer instantly; a real RS-485 link at 115200 baud needs ~1.6 ms per "
          "round trip (18 bytes), i.e. at most ~75 base reads/s over serial; use CAN or "
          "EtherCAT for 100 Hz and more.")


if __name__ == "__main__":
    main()
