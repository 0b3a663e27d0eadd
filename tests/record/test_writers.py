"""Writers and the table reader: Hypothesis round trips, disk-full mapping."""

from __future__ import annotations

import errno
import math
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fakes.fs import FillingFileSystem
from youbotloc.errors import SessionError
from youbotloc.record import session as fmt
from youbotloc.record.session import read_table
from youbotloc.record.writers import CsvAppender, DiskFullError, FileSystem, JsonlAppender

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
