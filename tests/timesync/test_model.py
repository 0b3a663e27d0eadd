"""ClockModel: robust fit against scripted offset and drift with outliers; signs; the log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.timesync.ntpfake import Step, make
from youbotloc.errors import TimeSyncError
from youbotloc.timesync.client import Measurement, SntpClient
from youbotloc.timesync.model import (
    ClockModel,
    read_measurements,
    write_measurement,
    write_measurements,
)

X0 = 10 ** 12


def scripted(n: int = 120, *, offset_ns: int = 2_500_000_000, drift: float = 40e-6,
             noise_ns: float = 5_000, outlier_every: int = 7, seed: int = 3,
             rmm_ns: int = 0) -> list[Measurement]:
    """Measurements every 2 s of a remote clock with a true offset and drift; every
    ``outlier_every``-th packet was queued for milliseconds (big delay, offset off by half)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = X0 + i * 2_000_000_000
        true = offset_ns + int(drift * (t - X0))
        delay = 100_000 + int(rng.integers(0, 20_000))
        err = int(rng.normal(0, noise_ns))
        if outlier_every and i % outlier_every == 3:
            extra = int(rng.integers(2_000_000, 20_000_000))
            delay += extra
            err += extra // 2 * (1 if i % 2 else -1)
        out.append(Measurement(t1_unix_ns=0, t2_unix_ns=0, t3_unix_ns=0, t4_unix_ns=0,
                               t_mono_ns=t, realtime_minus_mono_ns=rmm_ns,
                               offset_ns=true + err - rmm_ns, delay_ns=delay, stratum=8,
                               ref_id="127.127.1.1", server="test"))
    return out


def true_local(t_remote: int, offset_ns: int = 2_500_000_000, drift: float = 40e-6) -> float:
    # remote = mono + offset + drift (mono - X0)
    return X0 + (t_remote - offset_ns - X0) / (1 + drift)


def test_fit_recovers_offset_and_drift_despite_outliers() -> None:
    ms = scripted()
    m = ClockModel.fit(ms, outlier_sigma=3.0)
    assert m.n_total == 120
    assert 100 <= m.n_used < 120  # the queued packets are gone
    assert m.drift_ppm == pytest.approx(40.0, abs=0.05)
    for t_mono in (X0, X0 + 100 * 10 ** 9, X0 + 238 * 10 ** 9):
        t_remote = t_mono + 2_500_000_000 + int(40e-6 * (t_mono - X0))
        assert abs(m.to_local(t_remote) - t_mono) < 5_000  # 5 us against 5 us noise
    # a naive least-squares fit over everything is much worse: the outliers matter
    naive = ClockModel.fit(ms, outlier_sigma=1e9)
    t_remote = X0 + 2_500_000_000
    assert abs(naive.to_local(t_remote) - X0) > 3 * abs(m.to_local(t_remote) - X0)


def test_uncertainty_covers_the_error() -> None:
    ms = scripted(outlier_every=0, noise_ns=20_000)
    m = ClockModel.fit(ms)
    for t in range(X0 + 2_500_000_000, X0 + 240 * 10 ** 9, 10 ** 10):
        t_local = round(true_local(t))
        assert abs(m.to_local(t) - t_local) < 4 * m.uncertainty_at(t_local) + 2
    assert 1_000 < m.uncertainty_ns < 4_000  # 20 us / sqrt(120)
    assert m.asymmetry_bound_ns == m.min_delay_ns // 2
    assert m.residual_sigma_ns == pytest.approx(20_000, rel=0.25)
    assert m.uncertainty_at(X0 + 10 ** 13) > m.uncertainty_ns  # extrapolation is less certain


def test_remote_ahead_gives_earlier_corrected_stamps_end_to_end() -> None:
    # the whole chain: remote clock ahead by 3 s, measured by NTP, stamps corrected
    host, remote, tr = make(offset_ns=3_000_000_000, drift_ppm=0.0)
    c = SntpClient(tr, host, host)
    ms = []
    for _ in range(5):
        ms.append(c.measure())
        host.advance(10 ** 9)
    m = ClockModel.fit(ms)
    assert m.ntp_offset_ns == 3_000_000_000
    stamp_remote = remote.now_ns()
    corrected = m.to_local(stamp_remote)
    assert corrected < stamp_remote
    assert corrected == host.now_ns()
    assert corrected == remote.to_base(stamp_remote)


def test_drift_end_to_end_matches_truth() -> None:
    host, remote, tr = make(offset_ns=-40_000_000, drift_ppm=-25.0)
    c = SntpClient(tr, host, host)
    tr.default = Step(out_ns=80_000, back_ns=80_000)
    ms = []
    for i in range(60):
        tr.queue([Step(out_ns=80_000 + 1000 * (i % 5), back_ns=80_000 + 1000 * ((i + 2) % 5))])
        ms.append(c.measure())
        host.advance(5 * 10 ** 9)
    m = ClockModel.fit(ms)
    assert m.drift_ppm == pytest.approx(-25.0, abs=0.01)
    for _ in range(3):
        t_r = remote.now_ns()
        assert abs(m.to_local(t_r) - remote.to_base(t_r)) < 3_000
        host.advance(7 * 10 ** 9)


def test_realtime_minus_mono_is_folded_in() -> None:
    ms = scripted(outlier_every=0, rmm_ns=1_797_000_000 * 10 ** 9)
    m = ClockModel.fit(ms)
    assert abs(m.ntp_offset_ns - (2_500_000_000 + int(40e-6 * 119 * 10 ** 9) - 1_797_000_000
                                  * 10 ** 9)) < 10_000
    t_mono = X0 + 50 * 10 ** 9
    assert abs(m.to_local(t_mono + 2_500_000_000 + int(40e-6 * 50 * 10 ** 9)) - t_mono) < 5_000


def test_short_window_fits_no_drift() -> None:
    ms = scripted(n=3, outlier_every=0)  # 4 s span < 5 s
    m = ClockModel.fit(ms)
    assert m.drift == 0.0
    one = ClockModel.fit(ms[:1])
    assert one.n_used == 1 and one.uncertainty_ns >= ms[0].delay_ns / 2


def test_fit_needs_measurements() -> None:
    with pytest.raises(TimeSyncError, match="no clock measurements"):
        ClockModel.fit([])


def test_identity() -> None:
    m = ClockModel.identity()
    assert m.is_identity and m.to_local(123) == 123 and m.to_remote(5) == 5
    assert list(m.to_local_array(np.array([1, 2]))) == [1, 2]


@settings(max_examples=50, deadline=None)
@given(st.integers(-10 ** 12, 10 ** 12), st.floats(-500e-6, 500e-6),
       st.lists(st.integers(0, 10 ** 13), min_size=1, max_size=20))
def test_array_matches_scalar_and_inverts(offset: int, drift: float, ts: list[int]) -> None:
    m = ClockModel(offset_ns=offset, drift=drift, ref_mono_ns=X0)
    remote = [X0 + t for t in ts]
    arr = m.to_local_array(np.array(remote, dtype=np.int64))
    assert arr.dtype == np.int64
    assert list(arr) == [m.to_local(t) for t in remote]
    for t in remote:
        assert abs(m.to_local(m.to_remote(t)) - t) <= 1


def test_model_dict_round_trip() -> None:
    m = ClockModel.fit(scripted(n=20))
    assert ClockModel.from_dict(json.loads(json.dumps(m.to_dict()))) == m
    with pytest.raises(TimeSyncError, match="unknown keys"):
        ClockModel.from_dict({"offset": 1})


def test_log_round_trip_and_offline_refit(tmp_path: Path) -> None:
    ms = scripted(n=30)
    path = tmp_path / "clock.jsonl"
    with open(path, "w") as f:
        for m in ms:
            write_measurement(f, m)
    back = read_measurements(path)
    assert back == ms
    assert ClockModel.fit(back) == ClockModel.fit(ms)


def test_log_truncated_last_line_is_skipped(tmp_path: Path) -> None:
    ms = scripted(n=5)
    path = tmp_path / "clock.jsonl"
    write_measurements(path, ms)
    text = path.read_text()
    path.write_text(text + text.splitlines()[0][:40])  # killed mid-write
    assert read_measurements(path) == ms


def test_log_corrupt_middle_line_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "clock.jsonl"
    write_measurements(path, scripted(n=3))
    lines = path.read_text().splitlines()
    lines[1] = "{nonsense"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TimeSyncError, match=r"clock.jsonl:2: bad clock measurement"):
        read_measurements(path)
    with pytest.raises(TimeSyncError, match="not found"):
        read_measurements(tmp_path / "missing.jsonl")
    path.write_text('{"v": 99}\n{"v": 99}\n')
    with pytest.raises(TimeSyncError, match="version"):
        read_measurements(path)


@settings(max_examples=40, deadline=None)
@given(st.integers(-10 ** 13, 10 ** 13), st.floats(-300.0, 300.0),
       st.integers(10, 60), st.integers(1, 30))
def test_noise_free_fit_recovers_truth(offset: int, drift_ppm: float, n: int,
                                       step_s: int) -> None:
    host, remote, tr = make(offset_ns=offset, drift_ppm=drift_ppm)
    c = SntpClient(tr, host, host)
    ms = []
    for _ in range(n):
        ms.append(c.measure())
        host.advance(step_s * 10 ** 9)
    m = ClockModel.fit(ms)
    assert m.n_used == n
    assert m.drift_ppm == pytest.approx(drift_ppm, abs=1e-3)
    for t_host in (ms[0].t_mono_ns, host.now_ns()):
        t_r = remote.from_base(t_host)
        assert abs(m.to_local(t_r) - t_host) <= 50  # ns: rounding of the 200 us round trips


def test_a_fit_is_compared_with_the_true_clock_at_one_instant() -> None:
    """With 200 ppm of drift the offset moves 120 ms over the 10 minutes measured. The old
    comparison (the fit's offset at its reference time against the true offset at the end,
    as demo.json had it) reads that as an error of about 60 ms; at one instant the fit is off
    by the measurement noise only."""
    offset_ns, drift = 350_000_000, 200e-6
    ms = scripted(301, offset_ns=offset_ns, drift=drift)  # every 2 s, noisy, with outliers

    def true_offset(t: int) -> int:
        return offset_ns + int(drift * (t - X0))

    fit = ClockModel.fit(ms)
    old_error_ms = (fit.offset_ns - true_offset(ms[-1].t_mono_ns)) / 1e6
    assert abs(old_error_ms) > 50.0
    check = fit.against(true_offset)
    assert abs(check["offset_error_ms"]) < 0.005  # 5 us of noise on each measurement
    assert check["true_drift_ppm"] == pytest.approx(200.0, abs=1e-3)
    assert abs(check["drift_error_ppm"]) < 0.1
    # the instant is the fit's reference time, inside the measured window
    assert ms[0].t_mono_ns < check["at_host_mono_ns"] < ms[-1].t_mono_ns
    at = int(check["at_host_mono_ns"])
    assert check["true_offset_ms"] == pytest.approx(true_offset(at) / 1e6)
