"""The monitor against the simulated youBot PC (virtual time): corrected stamps match the
world's truth. Skipped when the simulation package is not installed."""

from __future__ import annotations

import threading

import pytest

from youbotloc.clock import VirtualClock
from youbotloc.config import default_config
from youbotloc.registry import DeviceContext
from youbotloc.timesync.client import Measurement, make_client
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.monitor import SyncMonitor

pytestmark = pytest.mark.timeout(60)


def test_monitor_against_sim_world() -> None:
    world_mod = pytest.importorskip("youbotloc.sim.world")
    pytest.importorskip("youbotloc.sim.ntp")
    cfg = default_config()
    clock = VirtualClock(world_mod.SIM_EPOCH_NS)
    ctx = DeviceContext(cfg, clock)
    world = world_mod.get_world(ctx)
    client = make_client(cfg.timesync, ctx)
    assert client is not None
    got: list[Measurement] = []
    done = threading.Event()

    def on_m(m: Measurement) -> None:
        got.append(m)
        if len(got) >= 90:
            done.set()

    with SyncMonitor(client, clock, interval_s=2.0, burst=4, on_measurement=on_m):
        assert done.wait(30.0)
    model = ClockModel.fit(got[:90], cfg.timesync.outlier_sigma)
    assert model.drift_ppm == pytest.approx(cfg.sim.remote_clock_drift_ppm, abs=0.5)
    remote = world.remote_clock
    for t_host in (got[0].t_mono_ns, got[45].t_mono_ns, got[89].t_mono_ns):
        t_r = remote.from_base(t_host)
        assert t_r - t_host == pytest.approx(cfg.sim.remote_clock_offset_s * 1e9, abs=5e6)
        corrected = model.to_local(t_r)
        assert corrected < t_r  # the simulated youBot PC is ahead
        assert abs(corrected - remote.to_base(t_r)) < 100_000  # 100 us
