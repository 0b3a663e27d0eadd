"""Benchmark: arm kinematics throughput and the set-point rate the TMCL arm driver reaches.

1. Forward kinematics + camera mount for N joint vectors: vectorised call against one call per
   pose (what a naive recorder/dataset loop would do), in the same run.
2. The TMCL serial arm on the fake modules over a pty (five single-axis modules; a pty has no
   baud-rate delay, so the wire-time ceiling of a real link is printed too): the raw request
   round-trip rate, then ``read()`` (positions,
   velocities), ``read()`` with positions only, and one move cycle (read + 5 MVP set-points),
   each as a rate and as a ratio to the raw round trip. The move cycle rate is the ceiling for
   ``arm_safety.command_rate_hz`` on that link.

Run: ``python bench/arm.py`` (about 20 s); ``--quick`` for a shorter run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._timing import rate
from tests.fakes.arm_modules import youbot_arm_modules
from tests.fakes.tmcl_module import PtyTmclServer
from youbotloc.config import DEFAULT_POSES, PluginSpec
from youbotloc.config.arm import MountConfig
from youbotloc.drivers.tmcl import AxisParam, Command
from youbotloc.registry import DeviceContext, create
from youbotloc.youbot import kinematics as k
from youbotloc.youbot.limits import DRIVER_LIMITS_RAD


def bench_kinematics(n: int) -> None:
    rng = np.random.default_rng(0)
    lo = np.array([a for a, _ in DRIVER_LIMITS_RAD])
    hi = np.array([b for _, b in DRIVER_LIMITS_RAD])
    q = lo + (hi - lo) * rng.random((n, 5))
    mount = k.mount_from_config(MountConfig())
    t0 = time.perf_counter()
    batch = k.camera_in_base(q, mount)
    t_vec = time.perf_counter() - t0
    m = min(n, 2000)
    t0 = time.perf_counter()
    loop = [k.camera_in_base(qi, mount) for qi in q[:m]]
    t_loop = (time.perf_counter() - t0) * n / m
    assert np.allclose(np.array(loop), batch[:m])
    print(f"kinematics, {n} poses (FK + mount):")
    print(f"  vectorised     {t_vec * 1e3:8.2f} ms  ({n / t_vec:12,.0f} poses/s)")
    print(f"  one by one     {t_loop * 1e3:8.2f} ms  ({n / t_loop:12,.0f} poses/s)")
    print(f"  speed-up       {t_loop / t_vec:8.1f} x")


def _measure(arm, read_velocity: bool, seconds: float,  # type: ignore[no-untyped-def]
             rows: list[tuple[str, float]]) -> None:
    if read_velocity:
        raw = rate(lambda: arm.transport.request(1, Command.GAP, AxisParam.ACTUAL_POSITION, 0),
                    seconds)
        rows.append(("raw request round trip", raw))
    label = "read() pos+vel" if read_velocity else "read() positions only"
    rows.append((label, rate(arm.read, seconds)))
    q = DEFAULT_POSES["viewing"]

    def cycle() -> None:
        arm.command_positions(q)
        arm.read()

    rows.append((f"move cycle ({'pos+vel' if read_velocity else 'pos'})", rate(cycle, seconds)))


def bench_serial(seconds: float) -> None:
    mods = youbot_arm_modules(DEFAULT_POSES["viewing"])
    rows: list[tuple[str, float]] = []
    with PtyTmclServer(mods.bus) as srv:
        for read_velocity in (True, False):
            params = {"transport": {"port": srv.port, "baudrate": 115200},
                      "read_velocity": read_velocity}
            with create("arm", PluginSpec("tmcl_serial", params), DeviceContext()) as arm:
                _measure(arm, read_velocity, seconds, rows)
    raw = rows[0][1]
    print("TMCL serial arm over a pty (no baud-rate delay), 5 modules:")
    for label, r in rows:
        print(f"  {label:<26} {r:9.1f} /s   ratio to raw round trip {r / raw:6.3f}")
    # a real UART adds the wire time: 9 + 9 bytes of 10 bits per request
    print("  wire-time ceiling of a move cycle on a real serial link (18 bytes x 10 bit per "
          "request):")
    for baud in (9600, 115200):
        per_request = 180 / baud
        for label, n in (("pos+vel", 15), ("pos", 10)):
            print(f"    {baud:>6} baud, {label:<8} {n:2d} requests: "
                  f"{1 / (n * per_request):6.1f} Hz")
    print("  (the move cycle rate bounds arm_safety.command_rate_hz, default 50 Hz)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter run")
    args = ap.parse_args()
    bench_kinematics(20_000 if args.quick else 200_000)
    bench_serial(0.5 if args.quick else 2.0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
