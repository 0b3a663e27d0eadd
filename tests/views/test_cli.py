"""``youbotloc run --viewer/--mcap``: what is asked for is checked before any work (the SDK,
the address, the file), each refusal one line and exit status 2."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from youbotloc.cli import main
from youbotloc.views.topics import EXTRA_HINT, sdk_problem


@pytest.fixture
def no_sdk(monkeypatch: pytest.MonkeyPatch) -> None:
    """foxglove-sdk not installed: importing it fails."""
    for name in [m for m in sys.modules if m == "foxglove" or m.startswith("foxglove.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "foxglove", None)


@pytest.mark.parametrize("flag", [["--viewer", "8765"], ["--mcap", "run.mcap"]])
def test_without_the_sdk_the_run_stops_before_any_work(
        no_sdk: None, flag: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import youbotloc.infer.runtime as runtime

    def no_run(*a: object, **k: object) -> None:
        raise AssertionError("the run started")

    monkeypatch.setattr(runtime, "run_live", no_run)
    monkeypatch.chdir(tmp_path)
    assert sdk_problem() is not None
    rc = main(["run", "--model", "missing.pt", "--no-sinks", *flag])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and EXTRA_HINT in err and "Traceback" not in err
    assert not (tmp_path / "run.mcap").exists()


@pytest.mark.parametrize(("value", "why"), [("host:0", "1..65535"), ("host:x", "not a number"),
                                            ("[::1", "missing ']'"), ("", "no host")])
def test_a_bad_viewer_address_is_refused(value: str, why: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["run", "--no-sinks", "--viewer", value])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and why in err and "--viewer" in err and len(err.splitlines()) == 1


def test_an_existing_recording_is_refused(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("foxglove")
    out = tmp_path / "run.mcap"
    out.write_bytes(b"old")
    rc = main(["run", "--no-sinks", "--mcap", str(out)])
    assert rc == 2 and "exists" in capsys.readouterr().err
    assert out.read_bytes() == b"old"


def test_a_port_in_use_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    import socket
    pytest.importorskip("foxglove")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["run", "--no-sinks", "--viewer", str(port)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and f"127.0.0.1:{port}" in err and len(err.splitlines()) == 1


def test_the_viewer_flags_reach_the_config() -> None:
    from youbotloc.cli import build_parser
    from youbotloc.cli.run import _apply
    cfg = _apply(build_parser().parse_args(
        ["run", "--viewer", "0.0.0.0:9000", "--viewer-jpeg-rate-hz", "2",
         "--viewer-trail-length", "50"]))
    vc = cfg.runtime.viewer
    assert vc.host_port() == ("0.0.0.0", 9000) and vc.jpeg_rate_hz == 2.0
    assert vc.trail_length == 50
    assert _apply(build_parser().parse_args(["run", "--viewer", "8765"])
                  ).runtime.viewer.host_port() == ("127.0.0.1", 8765)
