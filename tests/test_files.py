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


# -- open_regular / read_regular: the one check of an input file ------------------------------

def test_read_regular_refuses_special_files_and_big_ones(tmp_path: Path) -> None:
    import os

    from youbotloc.files import read_regular, read_text
    fifo = tmp_path / "poses.csv"
    os.mkfifo(fifo)  # nobody writes: reading would block for ever
    with pytest.raises(SessionError, match="poses.csv: cannot read the pose log: it is a FIFO"):
        read_regular(fifo, what="pose log", error=SessionError)
    with pytest.raises(YoubotlocError, match="it is a device"):
        read_regular("/dev/zero")  # would never end
    big = tmp_path / "big.txt"
    big.write_bytes(b"x" * 1001)
    with pytest.raises(YoubotlocError, match="1001 bytes, more than the 1000"):
        read_regular(big, max_bytes=1000)
    assert read_regular(big, max_bytes=None) == b"x" * 1001
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbft,x\n")
    assert read_text(bom) == "t,x\n"  # a spreadsheet's byte-order mark is dropped
    bom.write_bytes(b"\xff\xfe")
    with pytest.raises(YoubotlocError, match="not UTF-8"):
        read_text(bom)
    with pytest.raises(FileNotFoundError):
        read_regular(tmp_path / "missing")


def test_read_log_never_blocks_on_a_fifo(tmp_path: Path) -> None:
    import os
    p = tmp_path / "frames.csv"
    os.mkfifo(p)
    with pytest.raises(SessionError, match="FIFO"):
        read_log(p, _parse, error=SessionError)


# -- check_output: the one check of an output path ---------------------------------------------

def test_check_output_leaves_nothing_behind(tmp_path: Path) -> None:
    from youbotloc.files import check_output
    check_output(tmp_path / "a" / "b" / "summary.json", what="the summary")
    assert list(tmp_path.iterdir()) == []  # the folders it made to ask are gone again
    check_output(tmp_path / "ds", folder=True)
    assert list(tmp_path.iterdir()) == []


def test_check_output_refusals_are_one_line(tmp_path: Path) -> None:
    from youbotloc.errors import UsageError
    from youbotloc.files import check_output
    f = tmp_path / "a-file"
    f.write_text("x")
    with pytest.raises(UsageError, match="a-file/s.json: cannot write the summary there"):
        check_output(f / "s.json", what="the summary")
    with pytest.raises(UsageError, match="is a folder"):
        check_output(tmp_path, what="the summary")
    with pytest.raises(UsageError, match="exists and is not a folder"):
        check_output(f, folder=True)
    with pytest.raises(UsageError, match="MB free"):
        check_output(tmp_path / "m.pt", what="the model", need_bytes=1 << 62)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_check_output_on_a_read_only_folder(tmp_path: Path) -> None:
    import os
    import subprocess

    from youbotloc.errors import UsageError
    from youbotloc.files import check_output
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(ro)],
                           capture_output=True)
        if r.returncode:
            pytest.skip("root without mount: cannot make a read-only folder")
    else:
        ro.chmod(0o555)
    try:
        with pytest.raises(UsageError, match="cannot write the run summary there"):
            check_output(ro / "s.json", what="the run summary")
        with pytest.raises(UsageError, match="cannot write"):
            check_output(ro / "sub" / "s.json")
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(ro)], capture_output=True)
        else:
            ro.chmod(0o755)
