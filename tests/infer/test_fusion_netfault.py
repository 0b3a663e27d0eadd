"""``run --fusion`` with its odometry from the youBot PC across a faulted link (jitter, loss,
duplicates, reordering, then an outage; tests/fakes/netfault.py).

The runtime carries on: CNN poses from the local camera throughout, fused poses before and
after the outage, the odometry gap counted in the summary (by the youBot PC's stamps) and
logged. Real sockets and real time: a few seconds.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import cast

import pytest

from tests.fakes.netfault import FaultedYoubotPc, Faults, youbot_pc_clock
from tests.infer.conftest import LineBase, NumberedCamera, value_model
from youbotloc.clock import MonotonicClock
from youbotloc.config import PluginSpec, loads_config
from youbotloc.drivers.shim import ShimBase, load_key, write_key
from youbotloc.infer.notify import Notifier
from youbotloc.infer.runtime import Runtime
from youbotloc.registry import DeviceContext, create
from youbotloc.types import PoseEstimate

pytestmark = pytest.mark.timeout(60)

FAULTS = Faults(delay_s=0.005, jitter_s=0.002, loss=0.1, duplicate=0.05, reorder=0.05,
                reorder_s=0.01)


def test_fusion_carries_on_through_a_faulted_link_and_counts_the_gap(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    key_file = write_key(tmp_path / "shim.key")
    remote = youbot_pc_clock(17_000_000)
    events = tmp_path / "events.jsonl"
    cfg = loads_config("runtime:\n  pose_guard: {mode: off}\n  status_interval_s: 0.5\n"
                       f"  events: {events}\n"
                       "  fusion: {enabled: true, odom_rate_hz: 50}\n", "robot.yaml")
    poses: list[tuple[int, PoseEstimate]] = []
    with FaultedYoubotPc(LineBase(speed=0.5, clock=remote), clock=remote,
                         key=load_key(key_file), faults=FAULTS, seed=41) as pc:
        host, port = pc.shim_address
        clock = MonotonicClock()
        base = cast(ShimBase, create("base", PluginSpec(
            "shim", {"host": host, "port": port, "key": str(key_file)}),
            DeviceContext(clock=clock)))
        rt = Runtime(cfg, clock, value_model(), NumberedCamera(clock, fps=20.0), [],
                     base=base, fusion=True, notifier=Notifier({}),
                     on_pose=lambda p: poses.append((time.monotonic_ns(), p)))
        start, end = pc.outage(1.5, after_s=1.5)
        with caplog.at_level(logging.INFO, "youbotloc.infer.odometry"):  # base_back is INFO
            s = rt.run(seconds=4.5)
        link = base.stats
    assert s.stop_reason == "time"
    fused = [t for t, p in poses if p.source == "fused"]
    cnn = [t for t, p in poses if p.source == "cnn"]
    assert any(t < start for t in fused) and sum(t > end for t in fused) > 20  # fusing again
    assert sum(start < t < end for t in cnn) >= 20  # the camera is local: CNN poses go on
    assert s.odometry_gaps == 1 and 1.4 <= s.odometry_gap_max_s <= 2.3
    assert "odometry gap: no base sample for" in caplog.text
    assert link.drops == 1 and link.lost > 0 and link.rejected.get("replay", 0) > 0
    assert s.filter_resets == 0
    # the gap is in the run's events.jsonl too, stamped on the runtime's clock, between the
    # run's start and stop
    ev = [json.loads(line) for line in events.read_text().splitlines()]
    kinds = [e["kind"] for e in ev]
    assert kinds[0] == "start" and kinds[-1] == "stop" and ev[-1]["reason"] == "time"
    gaps = [e for e in ev if e["kind"] == "base_gap"]
    assert len(gaps) == 1 and 1.4 <= gaps[0]["gap_s"] <= 2.3
    assert abs((gaps[0]["to_t_ns"] - gaps[0]["from_t_ns"]) / 1e9 - gaps[0]["gap_s"]) < 1e-6
    assert gaps[0]["stamps_clock"] == "remote"       # measured by the youBot PC's stamps
    assert "base_error" in kinds and "base_back" in kinds  # the failed reads, and the return
    assert kinds.index("base_error") < kinds.index("base_back")
    assert {e["clock"] for e in ev} == {clock.name}
    ts = [e["t_ns"] for e in ev]
    assert ts == sorted(ts)
