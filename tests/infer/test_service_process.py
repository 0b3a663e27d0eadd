"""``youbotloc run`` as systemd runs it: a separate process with NOTIFY_SOCKET and
WATCHDOG_USEC, the simulated robot in real time, stopped with SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fakes.notify_socket import NotifySocket
from tests.infer.conftest import make_model_file

pytestmark = pytest.mark.timeout(120)


def test_sigterm_under_a_fake_service_manager(tmp_path: Path) -> None:
    from youbotloc.model.export import export_onnx
    pt = make_model_file(tmp_path / "m.pt", width=84, height=47, input_size=(84, 47),
                         arm_pose=(2.9496, 0.65, -1.85, 3.25, 2.9234))
    onnx_path = tmp_path / "m.onnx"
    export_onnx(pt, onnx_path)
    cfg = tmp_path / "robot.yaml"
    out = tmp_path / "poses.jsonl"
    cfg.write_text(f"""
camera: {{plugin: sim, params: {{fps: 30, scale: 0.125}}}}
sim: {{realtime: true}}
sinks: [{{plugin: jsonl, params: {{path: {out}}}}}]
runtime: {{model: {onnx_path}, status_interval_s: 0.5}}
""")
    sock = NotifySocket(tmp_path / "notify")
    env = dict(os.environ, **sock.env, WATCHDOG_USEC="400000")
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from youbotloc.cli import main; "
                             "sys.exit(main())", "-c", str(cfg), "run",
                             "--summary", str(tmp_path / "s.json")],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None  # piped
    try:
        ready = sock.wait_for("READY", 60)
        assert ready is not None, proc.stderr.read() if proc.poll() is not None else "no READY"
        time.sleep(1.5)
        n_before_stop = len(out.read_text().splitlines()) if out.exists() else 0
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=15)
        stop_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, err
    assert stop_s < 5  # TimeoutStopSec=15 in the unit
    assert n_before_stop >= 20  # poses flowed while the service was up
    kinds = [next(iter(m)) for _, m in sock.messages]
    # start-up (model load, first frame) pings the watchdog too, then READY, ..., STOPPING
    assert [k for k in kinds if k != "WATCHDOG"][0] == "READY" and kinds[-1] == "STOPPING"
    assert kinds.count("WATCHDOG") >= 5  # every 200 ms for 1.5 s
    assert any("fps" in m.get("STATUS", "") for _, m in sock.messages[1:])
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["stop_reason"] == "stopped" and s["poses"] >= 20
    assert s["latency_mean_ms"] > 0  # real time now: capture-to-pose latency is measured
