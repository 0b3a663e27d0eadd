"""The run's summary line and STATUS text: latency on a clock that moves, the wall-clock
compute time where the clock stood still (virtual time), never a latency of 0.0 ms."""

from __future__ import annotations

from youbotloc.infer.summary import RunSummary, StatusLine


def _summary(poses: list[tuple[float, float]], seconds: float = 2.0) -> RunSummary:
    s = RunSummary()
    for latency_ms, compute_ms in poses:
        s.add_cnn_pose(latency_ms, compute_ms)
    s.seconds = seconds
    s.finish(camera_dropped=0, fusion=None, cnn_counts={}, geometric_counts={}, sinks=[])
    return s


def test_virtual_time_shows_the_wall_clock_compute_instead_of_a_zero_latency() -> None:
    # a virtual clock does not move while the network runs: every latency is exactly 0
    s = _summary([(0.0, 20.0), (0.0, 30.0), (0.0, 28.0)])
    line = s.line()
    assert line.startswith("3 poses in 2.0 s (1.5 fps), compute 26.0 ms per pose (wall clock; "
                           "the runtime's clock is virtual), 0 stale frames dropped"), line
    assert "latency" not in line
    status = StatusLine().text(s, [0.0, 0.0, 0.0], 2.0, model_hash="abc", fusion=None,
                               cnn_counts={}, geometric=None, withheld=False)
    assert status == "1.5 fps, compute 26.0 ms per pose (wall clock), 0 stale dropped, model abc"


def test_a_clock_that_moves_shows_latency_and_compute() -> None:
    s = _summary([(10.0, 8.0), (14.0, 9.0)])
    assert ("2 poses in 2.0 s (1.0 fps), latency 12.0 ms mean / 13.8 ms p95, compute 8.5 ms "
            "per pose, 0 stale frames dropped") in s.line()
    # one pose that took clock time is enough: the clock moves
    assert "latency" in _summary([(0.0, 8.0), (0.5, 8.0)]).line()
    status = StatusLine().text(s, [10.0, 14.0], 2.0, model_hash="abc", fusion=None,
                               cnn_counts={}, geometric=None, withheld=False)
    assert status == "1.0 fps, latency 12.0 ms (p95 13.8), 0 stale dropped, model abc"
