"""``record`` across a faulted link to the youBot PC: jitter, loss, duplicates, reordering and
an outage, on the shim stream and the NTP exchanges at once (tests/fakes/netfault.py).

The recording carries on through all of it and finishes; the outage is in ``events.jsonl``
(a ``base_gap`` with its length by the youBot PC's stamps, the read errors and the
reconnect); ``base.csv`` holds no sample twice or out of order; and the clock model from
``clock.jsonl`` still corrects the stamps to within half a millisecond.
"""

from __future__ import annotations

import csv
import dataclasses
import statistics
import time
from pathlib import Path

import pytest

from tests.fakes.gap_cameras import UnpluggedCamera
from tests.fakes.netfault import FaultedYoubotPc, Faults, youbot_pc_clock
from tests.fakes.record_world import recorder_config
from tests.infer.conftest import LineBase
from youbotloc.clock import REMOTE, MonotonicClock, RealtimeClock
from youbotloc.config import PluginSpec, TimesyncConfig
from youbotloc.drivers.shim import load_key, write_key
from youbotloc.record.clocksync import fit_clock_model, read_measurements
from youbotloc.record.recorder import Devices, record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext
from youbotloc.timesync.model import ClockModel

pytestmark = pytest.mark.timeout(90)

OFFSET_NS = 23_456_789
FAULTS = Faults(delay_s=0.005, jitter_s=0.002, loss=0.1, duplicate=0.05, reorder=0.05,
                reorder_s=0.01)


def test_record_carries_on_through_a_faulted_link_with_the_gap_in_events(
        tmp_path: Path) -> None:
    key_file = write_key(tmp_path / "shim.key")
    remote = youbot_pc_clock(OFFSET_NS)
    with FaultedYoubotPc(LineBase(speed=0.5, clock=remote), clock=remote, key=load_key(key_file),
                         faults=FAULTS, seed=31) as pc:
        host, port = pc.shim_address
        ntp_host, ntp_port = pc.ntp_address
        shim = PluginSpec("shim", {"host": host, "port": port, "key": str(key_file)})
        cfg = dataclasses.replace(
            recorder_config(), base=shim,
            timesync=TimesyncConfig(remote=f"{ntp_host}:{ntp_port}", interval_s=0.2,
                                    timeout_s=0.1))
        ctx = DeviceContext(cfg, MonotonicClock())
        cam = UnpluggedCamera(ctx, fps=10, lose_at_s=1e6, down_s=0.0)
        out_start, out_end = pc.outage(1.5, after_s=2.0)
        t0 = time.monotonic_ns()
        out = record_session(cfg, ctx, tmp_path / "s", 5.0, devices=Devices(camera=cam),
                             arm=False)
        shim_path, ntp_path = (r.snapshot() for r in pc.relays)
    assert out_start > t0  # the cut came during the recording
    sess = Session.open(out)
    assert sess.state == "finished" and sess.meta["stop_reason"] == "duration"
    events = sess.events()
    kinds = [e["kind"] for e in events]
    gaps = [e for e in events if e["kind"] == "base_gap"]
    assert len(gaps) == 1, kinds
    assert 1.4 <= gaps[0]["gap_s"] <= 2.3 and gaps[0]["sample_clock"] == REMOTE
    assert "reconnect" in kinds and any(e["kind"] == "error" and "base read failed" in
                                        e["message"] for e in events)
    assert any(e["kind"] == "timesync" for e in events)  # bursts lost in the outage, said so
    # base.csv: every sample once, in order, before and after the outage
    with open(out / "base.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    t = [int(r["t_ns"]) for r in rows]
    assert all(b > a for a, b in zip(t, t[1:])), "a base sample twice or out of order"
    assert t[-1] > gaps[0]["after_t_ns"] and len(rows) > 200
    # the link really was faulted both ways, and the shim stream lost datagrams to it
    for st in (shim_path.to_client, ntp_path.to_server, ntp_path.to_client):
        assert st.lost > 0
    for st in (shim_path.to_client, shim_path.to_server, ntp_path.to_server):
        assert st.outage > 0  # the stream, the HELLOs, the NTP requests
    assert shim_path.to_client.duplicated > 0 and shim_path.to_client.reordered > 0
    device_stats = sess.meta["device_stats"]["base"]
    assert device_stats["lost"] >= shim_path.to_client.lost and device_stats["drops"] == 1
    # the clock model from clock.jsonl: within 0.5 ms of the youBot PC's true offset
    model = fit_clock_model(read_measurements(out / "clock.jsonl"), TimesyncConfig().outlier_sigma)
    assert isinstance(model, ClockModel) and model.n_used >= 10
    rmm = RealtimeClock().now_ns() - MonotonicClock().now_ns()
    truth = remote.from_base(model.ref_mono_ns + rmm) - model.ref_mono_ns
    err = model.remote_minus_local_ns(model.ref_mono_ns) - truth
    assert abs(err) <= 500_000, f"clock model off by {err / 1e6:+.3f} ms"
    # corrected stamps come out just before the recorder received them: the one-way delay
    # (5 +- 2 ms), plus at most one poll of the recorder (10 ms)
    lag = [int(r["t_read_ns"]) - int(r["t_local_ns"]) for r in rows if r["t_local_ns"] != "-1"]
    assert 3e6 <= statistics.median(lag) <= 25e6
