"""Writers and the table reader: Hypothesis round trips, disk-full mapping."""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fakes.fs import FillingFileSystem
from youbotloc.clock import VirtualClock
from youbotloc.errors import SessionError
from youbotloc.record import session as fmt
from youbotloc.record.session import read_table
from youbotloc.writers import (
    CsvAppender,
    DiskFullError,
    EventLogHandler,
    FileSystem,
    JsonlAppender,
    event,
)

#: one ground-truth row: t_ns, clock, x, y, yaw
Row = tuple[int, str, float, float, float]

rows = st.lists(st.tuples(st.integers(-2**63, 2**63 - 1),
                          st.sampled_from(["host_mono", "remote", "bag"]),
                          st.floats(allow_nan=False, allow_infinity=False),
                          st.floats(allow_nan=False, allow_infinity=False, width=32),
                          st.floats(-math.pi, math.pi)), max_size=30)


@settings(max_examples=60, deadline=None)
@given(rows)
def test_csv_round_trip(data: list[Row]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "gt.csv"
        a = CsvAppender(FileSystem(), path, fmt.GROUND_TRUTH_COLUMNS)
        for r in data:
            a.write([r[0], r[1], repr(r[2]), repr(r[3]), repr(r[4])])
        a.close()
        cols, torn = read_table(path, fmt.GROUND_TRUTH_COLUMNS)
    assert torn == 0
    assert cols["t_ns"].tolist() == [r[0] for r in data]
    assert cols["clock"].tolist() == [r[1] for r in data]
    assert cols["x"].tolist() == [r[2] for r in data]
    assert cols["y"].tolist() == [r[3] for r in data]
    assert cols["yaw"].tolist() == [r[4] for r in data]


@settings(max_examples=40, deadline=None)
@given(rows, st.integers(1, 60))
def test_any_truncation_loses_at_most_the_last_row(data: list[Row], cut: int) -> None:
    """Cutting the file anywhere (a kill mid-write) keeps every complete row before the cut."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "gt.csv"
        a = CsvAppender(FileSystem(), path, fmt.GROUND_TRUTH_COLUMNS)
        for r in data:
            a.write([r[0], r[1], repr(r[2]), repr(r[3]), repr(r[4])])
        a.close()
        raw = path.read_bytes()
        n_cut = max(0, len(raw) - cut)
        path.write_bytes(raw[:n_cut])
        complete = raw[:n_cut].count(b"\n") - 1  # rows fully written (header excluded)
        cols, _ = read_table(path, fmt.GROUND_TRUTH_COLUMNS)
    assert cols["t_ns"].tolist() == [r[0] for r in data][:max(0, complete)]


def test_csv_refuses_existing_file_and_wrong_width(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("x\n")
    with pytest.raises(SessionError, match="already exists"):
        CsvAppender(FileSystem(), tmp_path / "a.csv", ("x",))
    a = CsvAppender(FileSystem(), tmp_path / "b.csv", ("x", "y"))
    with pytest.raises(ValueError):
        a.write([1])


def test_enospc_becomes_disk_full_error(tmp_path: Path) -> None:
    fs = FillingFileSystem(budget=40)
    a = JsonlAppender(fs, tmp_path / "e.jsonl")
    a.write({"k": 1})
    with pytest.raises(DiskFullError) as info:
        a.write({"k": "x" * 100})
    assert info.value.errno == errno.ENOSPC
    a.close()
    assert fmt.read_jsonl(tmp_path / "e.jsonl") == [{"k": 1}]


# -- events.jsonl through the log -------------------------------------------------------------

def _events(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_event_log_handler_writes_tagged_records_only(tmp_path: Path) -> None:
    clock = VirtualClock(5_000_000_000, name="host_mono")
    h = EventLogHandler(tmp_path / "events.jsonl", clock)
    lg = logging.getLogger("youbotloc.test_events")
    lg.addHandler(h)
    lg.setLevel(logging.INFO)
    try:
        lg.warning("odometry gap: no base sample for %.3f s", 1.5,
                   extra=event("odometry_gap", gap_s=1.5))
        lg.warning("an ordinary warning")          # not an event: not in the file
        clock.advance(250_000_000)
        lg.info("back", extra=event("odometry_back"))
        h.note("stop", "the run ended", reason="seconds")
    finally:
        lg.removeHandler(h)
        h.close()
    ev = _events(tmp_path / "events.jsonl")
    # the expected lines are written out by hand from the record format of docs/record.md
    assert ev == [
        {"t_ns": 5_000_000_000, "clock": "host_mono", "kind": "odometry_gap",
         "message": "odometry gap: no base sample for 1.500 s", "level": "warning", "gap_s": 1.5},
        {"t_ns": 5_250_000_000, "clock": "host_mono", "kind": "odometry_back",
         "message": "back", "level": "info"},
        {"t_ns": 5_250_000_000, "clock": "host_mono", "kind": "stop",
         "message": "the run ended", "reason": "seconds"},
    ]
    assert h.written == 3 and h.failed == 0


def test_event_log_handler_appends_and_survives_a_full_disk(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    path.write_text('{"kind": "earlier"}\n')
    clock = VirtualClock(0)
    h = EventLogHandler(path, clock, fs=FillingFileSystem(budget=120))
    for i in range(5):                               # ~90 bytes each: the 2nd hits ENOSPC
        h.note("gap", f"gap {i}")
    h.close()
    assert h.written == 1 and h.failed == 4          # counted, never raised
    assert [e["kind"] for e in _events(path)] == ["earlier", "gap"]


def test_event_log_handler_refuses_an_unwritable_path(tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("")
    with pytest.raises(SessionError, match="cannot open the events file"):
        EventLogHandler(tmp_path / "a-file" / "events.jsonl", VirtualClock(0))
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(SessionError, match="not a regular file"):
        EventLogHandler(tmp_path / "fifo", VirtualClock(0))
    h = EventLogHandler(tmp_path / "new" / "events.jsonl", VirtualClock(0))  # folders made
    h.close()
    assert (tmp_path / "new" / "events.jsonl").is_file()


def test_sync_does_not_hold_the_appenders_lock(tmp_path: Path) -> None:
    """An fsync that takes seconds (heavy write-out) must not block the threads appending rows:
    the base poller writes at 100 Hz through the same appender."""
    import threading

    entered, release = threading.Event(), threading.Event()

    class SlowSync(FileSystem):
        def fsync(self, fd: int) -> None:
            entered.set()
            assert release.wait(10.0)
            super().fsync(fd)

    a = CsvAppender(SlowSync(), tmp_path / "base.csv", ["t"])
    written = threading.Event()

    def rows() -> None:
        a.write([1])
        a.write([2])
        written.set()

    syncer, writer = threading.Thread(target=a.sync), threading.Thread(target=rows)
    syncer.start()
    try:
        assert entered.wait(10.0)
        writer.start()
        # with the lock held through the fsync the rows would wait for the release
        assert written.wait(10.0), "rows blocked behind the fsync"
        assert syncer.is_alive()  # still in its fsync
    finally:
        release.set()
        syncer.join(10.0)
        writer.join(10.0)
    a.close()
    assert (tmp_path / "base.csv").read_text().split() == ["t", "1", "2"]


def test_write_out_advises_the_kernel_and_keeps_the_bytes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, int, int]] = []
    real = os.posix_fadvise

    def record(fd: int, offset: int, length: int, advice: int) -> None:
        calls.append((offset, length, advice))
        real(fd, offset, length, advice)

    monkeypatch.setattr(os, "posix_fadvise", record)
    fs = FileSystem()
    data = os.urandom(70_000)
    fs.write_file(tmp_path / "a.jpg", data)
    assert calls == []  # the kernel's writeback unless asked
    fs.write_file(tmp_path / "b.jpg", data, write_out=True)
    assert calls == [(0, 0, os.POSIX_FADV_DONTNEED)]
    fs.drop_cached(tmp_path / "b.jpg")
    fs.drop_cached(tmp_path / "gone.jpg")  # best effort: a missing file is fine
    assert calls == [(0, 0, os.POSIX_FADV_DONTNEED)] * 2
    assert (tmp_path / "a.jpg").read_bytes() == data == (tmp_path / "b.jpg").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.jpg", "b.jpg"]  # no temporaries
