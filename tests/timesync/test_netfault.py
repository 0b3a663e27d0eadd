"""Clock sync across a faulted network: the youBot PC's NTP responder runs with a known offset
behind the seeded fault relay (tests/fakes/netfault.py), and what ``timesync check`` and the
recorder's clock model estimate is compared with that truth.

Targets: within 0.5 ms under 5 ms +- 2 ms delay each way and 10 % loss each way; with 10 ms
one way and 0 the other, no worse than half the asymmetry (NTP cannot see it: the error *is*
half the asymmetry). ``bench/netfault.py`` prints the table over more cases and seeds.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import require_tool
from tests.fakes.chrony import free_udp_port
from tests.fakes.netfault import FaultRelay, Faults, netem_on_loopback
from tests.fakes.waiting import wait_until
from youbotloc.cli import main
from youbotloc.clock import DriftingClock, MonotonicClock, RealtimeClock
from youbotloc.config.timesync import TimesyncConfig
from youbotloc.record.clocksync import ClockLink, fit_clock_model
from youbotloc.timesync.client import SntpClient
from youbotloc.timesync.model import ClockModel
from youbotloc.timesync.server import NtpServer
from youbotloc.timesync.transport import UdpTransport

pytestmark = pytest.mark.timeout(120)

MS = 1_000_000
OFFSET_NS = 23_456_789  # the youBot PC's clock is this far ahead of ours
DRIFT_PPM = 40.0
JITTERY = Faults(delay_s=0.005, jitter_s=0.002, loss=0.1)
MAX_ERROR_NS = MS // 2


@contextlib.contextmanager
def faulted_ntp(to_server: Faults, to_client: Faults, seed: int
                ) -> Iterator[tuple[FaultRelay, DriftingClock]]:
    """An NTP responder on a clock OFFSET_NS ahead (drifting DRIFT_PPM) behind the relay."""
    remote = DriftingClock(RealtimeClock(), offset_ns=OFFSET_NS, drift_ppm=DRIFT_PPM)
    with NtpServer(remote, port=0) as srv, FaultRelay(srv.address, to_server=to_server,
                                                      to_client=to_client, seed=seed) as relay:
        yield relay, remote


def _truth_ntp_offset(remote: DriftingClock, t_realtime_ns: int) -> int:
    """Remote minus local realtime at ``t_realtime_ns``, from the clock's own definition."""
    return remote.from_base(t_realtime_ns) - t_realtime_ns


def _check_json(relay: FaultRelay, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    host, port = relay.address
    rc = main(["timesync", "check", f"{host}:{port}", "--interval", "0.05", "--timeout", "0.1",
               "--max-offset-ms", "1000", "--json"])
    assert rc == 0
    report: dict[str, object] = json.loads(capsys.readouterr().out)
    return report


def _window_truth(remote: DriftingClock, report: dict[str, object]) -> int:
    samples = report["samples"]
    assert isinstance(samples, list)
    mid = (samples[0]["t1_unix_ns"] + samples[-1]["t4_unix_ns"]) // 2
    return _truth_ntp_offset(remote, mid)


def _recorder_model(relay: FaultRelay, n: int = 30) -> tuple[ClockLink, ClockModel]:
    """The recorder's clock link measuring across the relay until it has ``n`` measurements
    (burst 4, the default; every 20 ms instead of 2 s), and the refit ``dataset build`` does."""
    mono = MonotonicClock()
    client = SntpClient(UdpTransport(*relay.address), RealtimeClock(), mono, timeout_s=0.1)
    link = ClockLink(client, mono, interval_s=0.02, burst=4)
    link.start()
    try:
        assert wait_until(lambda: len(link.measurements) >= n, 30.0)
    finally:
        link.halt()
        link.stop()
    model = fit_clock_model(link.measurements, TimesyncConfig().outlier_sigma)
    assert isinstance(model, ClockModel)
    return link, model


def _model_error_ns(model: ClockModel, remote: DriftingClock) -> int:
    """The fitted remote-minus-host_mono offset at the window's centre, minus the truth."""
    mono, rt = MonotonicClock(), RealtimeClock()
    m0 = mono.now_ns()
    rmm = rt.now_ns() - m0  # realtime - monotonic, which the measurements carry too
    truth = remote.from_base(model.ref_mono_ns + rmm) - model.ref_mono_ns
    return model.remote_minus_local_ns(model.ref_mono_ns) - truth


def test_check_within_half_a_millisecond_under_jitter_and_loss(
        capsys: pytest.CaptureFixture[str]) -> None:
    with faulted_ntp(JITTERY, JITTERY, seed=1) as (relay, remote):
        r = _check_json(relay, capsys)
        st = relay.snapshot()
    err = r["offset_ns"] - _window_truth(remote, r)  # type: ignore[operator]
    assert abs(err) <= MAX_ERROR_NS, f"offset error {err / MS:+.3f} ms"
    assert st.to_server.lost + st.to_client.lost > 0  # the loss did happen
    assert 6 * MS <= r["delay_ns"] <= 14 * MS  # type: ignore[operator]  # 2 x (5 +- 2) ms


def test_recorder_model_within_half_a_millisecond_under_jitter_and_loss() -> None:
    with faulted_ntp(JITTERY, JITTERY, seed=3) as (relay, remote):
        link, model = _recorder_model(relay)
        st = relay.snapshot()
    assert st.to_server.lost > 0 and st.to_client.lost > 0
    err = _model_error_ns(model, remote)
    assert abs(err) <= MAX_ERROR_NS, f"refit error {err / MS:+.3f} ms"
    live = link.monitor.model if link.monitor is not None else None
    assert live is not None  # the live correction: the last 30 measurements
    assert abs(_model_error_ns(live, remote)) <= MAX_ERROR_NS
    # lost exchanges inside a burst are retried by the burst; a burst wholly lost is counted
    assert link.failures <= 2


def test_asymmetric_delay_costs_half_the_asymmetry_and_no_more(
        capsys: pytest.CaptureFixture[str]) -> None:
    """10 ms on the way to the server, 0 on the way back: every exchange reads the server
    5 ms further ahead than it is, and nothing an NTP client sees tells it so (with jitter and
    loss on top: bench/netfault.py)."""
    there, back = Faults(delay_s=0.010), Faults()
    with faulted_ntp(there, back, seed=4) as (relay, remote):
        r = _check_json(relay, capsys)
        _, model = _recorder_model(relay, n=16)
    half = 5 * MS  # half the asymmetry
    err = r["offset_ns"] - _window_truth(remote, r)  # type: ignore[operator]
    assert half - MAX_ERROR_NS <= err <= half + MAX_ERROR_NS, f"{err / MS:+.3f} ms"
    assert abs(err) <= r["asymmetry_bound_ns"]  # type: ignore[operator]
    m_err = _model_error_ns(model, remote)
    assert half - MAX_ERROR_NS <= m_err <= half + MAX_ERROR_NS, f"{m_err / MS:+.3f} ms"
    assert abs(m_err) <= model.asymmetry_bound_ns


def test_timesync_serve_under_faketime_across_the_relay(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The real ``youbotloc timesync serve`` in its own process, its clock set 250 ms ahead
    by libfaketime (as the chrony test does), measured across the jittery, lossy relay."""
    faketime = require_tool("faketime")
    port = free_udp_port()
    env = {**os.environ, "FAKETIME_DONT_FAKE_MONOTONIC": "1"}
    proc = subprocess.Popen([faketime, "-f", "+0.25s", sys.executable, "-m", "youbotloc",
                             "timesync", "serve", "--port", str(port), "--duration", "60"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        probe = SntpClient(UdpTransport("127.0.0.1", port), RealtimeClock(), MonotonicClock(),
                           timeout_s=0.2)
        deadline = time.monotonic() + 20.0
        while True:  # the server is up once it answers
            try:
                probe.measure()
                break
            except Exception:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
        with FaultRelay(("127.0.0.1", port), to_server=JITTERY, to_client=JITTERY,
                        seed=5) as relay:
            r = _check_json(relay, capsys)
    finally:
        proc.terminate()
        proc.wait(10)
    err = r["offset_ns"] - 250 * MS  # type: ignore[operator]
    assert abs(err) <= MAX_ERROR_NS, f"offset error {err / MS:+.3f} ms"


def test_check_across_netem_where_the_kernel_has_it(tmp_path: Path) -> None:
    """The same target with the kernel's own netem (``delay 5ms 2ms loss 10%`` on the
    loopback of a private network namespace, so each way is delayed and lossy once) in front
    of ``timesync serve`` on this machine's clock (the truth: offset 0). Skipped where netem
    is missing (this project's CI kernel answers "Specified qdisc kind is unknown")."""
    why = netem_on_loopback()
    if why is not None:
        pytest.skip(f"no netem here: {why}")
    script = tmp_path / "netem.sh"
    out = tmp_path / "check.json"
    py = sys.executable
    script.write_text(
        "set -e\nip link set lo up\n"
        "tc qdisc add dev lo root netem delay 5ms 2ms loss 10%\n"
        f"{py} -m youbotloc timesync serve --port 12399 --duration 30 2>/dev/null &\n"
        "SERVE=$!\nsleep 2\n"
        f"{py} -m youbotloc timesync check 127.0.0.1:12399 --interval 0.05 --timeout 0.1 "
        f"--json > {out}\n"
        "kill $SERVE\nwait $SERVE || true\n")
    r = subprocess.run(["unshare", "-rn", "sh", str(script)], capture_output=True, text=True,
                       timeout=90, env=os.environ.copy())
    assert r.returncode == 0, r.stderr
    report = json.loads(out.read_text())
    assert report["delay_ns"] >= 6 * MS  # netem did delay
    assert abs(report["offset_ns"]) <= MAX_ERROR_NS, f"{report['offset_ns'] / MS:+.3f} ms"
