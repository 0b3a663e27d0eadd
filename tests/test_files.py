"""youbotloc.files.read_log: the one torn-last-line rule for append-only logs."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from youbotloc.errors import SessionError, YoubotlocError
from youbotloc.files import atomic_path, read_log

# a line as a writer appends it: any text without the newline that ends it
text = st.text(st.characters(blacklist_characters="\n", blacklist_categories=["Cs"]),
               max_size=20)
good = text.filter(lambda s: not s.startswith("!"))


def _parse(_n: int, line: str) -> str | None:
    if line.startswith("!"):
        raise ValueError("refused")
    return line


def _write(data: bytes) -> tuple[tempfile.TemporaryDirectory[str], Path]:
    d = tempfile.TemporaryDirectory()
    p = Path(d.name) / "log.txt"
    p.write_bytes(data)
    return d, p


@settings(max_examples=120, deadline=None)
@given(st.lists(good, max_size=15), text)
def test_complete_lines_are_kept_and_a_last_line_without_newline_is_torn(lines: list[str],
                                                                          tail: str) -> None:
    # the tail may be anything, even a line parse would refuse: it is never parsed
    data = "".join(s + "\n" for s in lines) + tail
    d, p = _write(data.encode("utf-8"))
    with d:
        got = read_log(p, _parse)
    assert got.items == lines
    assert got.torn == (1 if tail else 0)


@settings(max_examples=120, deadline=None)
@given(st.lists(good, max_size=15), st.data(), text)
def test_a_malformed_complete_line_is_an_error_naming_file_and_line(lines: list[str],
                                                                    data: st.DataObject,
                                                                    tail: str) -> None:
    k = data.draw(st.integers(0, len(lines)))
    bad = [*lines[:k], "!bad", *lines[k:]]
    d, p = _write(("".join(s + "\n" for s in bad) + tail).encode("utf-8"))
    with d, pytest.raises(SessionError) as info:
        read_log(p, _parse, error=SessionError)
    assert str(info.value) == f"{p}:{k + 1}: refused"


def test_blank_and_header_lines_can_be_left_out(tmp_path: Path) -> None:
    p = tmp_path / "t.csv"
    p.write_bytes(b"h\n\na\nb\n")
    got = read_log(p, lambda n, s: None if n == 1 or not s else s)
    assert got.items == ["a", "b"] and got.torn == 0


def test_bytes_that_are_not_utf8(tmp_path: Path) -> None:
    p = tmp_path / "x.jsonl"
    p.write_bytes(b"a\n\xff\xfe\n")
    with pytest.raises(YoubotlocError, match=r"x\.jsonl:2: .*utf-8"):
        read_log(p, _parse)
    p.write_bytes(b"a\n\xff\xfe")  # cut inside a multibyte character: torn, not corrupt
    got = read_log(p, _parse)
    assert got.items == ["a"] and got.torn == 1


def test_missing_file_is_left_to_the_caller(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "nope", _parse)
    with pytest.raises(SessionError, match="cannot read"):
        read_log(tmp_path, _parse, error=SessionError)  # a folder


def test_atomic_path_replaces_the_file_only_when_the_block_succeeds(tmp_path: Path) -> None:
    target = tmp_path / "model.pt"
    target.write_bytes(b"old")
    with atomic_path(target, mode=0o600) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".model.pt.") and tmp.suffix == ".tmp"
        tmp.write_bytes(b"new")
        assert target.read_bytes() == b"old"  # a reader still sees the whole old file
    assert target.read_bytes() == b"new" and (target.stat().st_mode & 0o777) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt"]


def test_atomic_path_leaves_the_old_file_and_no_temporary_on_an_error(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    target.write_text("{}")
    with pytest.raises(OSError, match="No space left"):
        with atomic_path(target) as tmp:
            tmp.write_text('{"half": ')
            raise OSError(28, "No space left on device")
    assert target.read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with pytest.raises(KeyboardInterrupt):  # an interrupt cleans up as well
        with atomic_path(tmp_path / "new.csv", fsync=False) as tmp:
            tmp.write_text("a,b\n")
            raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
