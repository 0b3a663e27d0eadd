"""The ``record``, ``dataset`` and ``bag`` subcommands end to end (exit codes, messages)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import pytest

from tests.fakes.record_world import record_fake
from youbotloc.cli import main
from youbotloc.dataset.format import Dataset


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory):
    return record_fake(tmp_path_factory.mktemp("cli") / "s", 3.0)


def test_dataset_build_and_info(session: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ds"
    rc = main(["dataset", "build", str(session), "--out", str(out), "--keep", "0:2",
               "--image-size", "32x24", "--no-plot"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "label source: ground_truth" in text
    assert "kept" in text and "window" in text
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 61 and info["image"]["width"] == 32  # 60 x 33.333333 ms < 2 s
    assert main(["dataset", "info", str(session)]) == 0
    assert "frames: 91" in capsys.readouterr().out


def test_dataset_build_errors_are_one_line(session: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "x").write_text("")
    rc = main(["dataset", "build", str(session), "--out", str(tmp_path / "ds")])
    err = capsys.readouterr().err
    assert rc == 2 and "already exists" in err and "Traceback" not in err
    rc = main(["dataset", "build", str(tmp_path / "nope"), "--out", str(tmp_path / "d2")])
    assert rc == 2 and "no such session" in capsys.readouterr().err
    rc = main(["dataset", "build", str(session), "--out", str(tmp_path / "d3"),
               "--keep", "abc"])
    assert rc == 2 and "START:END" in capsys.readouterr().err
    rc = main(["dataset", "build", str(session), "--out", str(tmp_path / "d4"),
               "--labels", "external"])
    assert rc == 2 and "--labels-file" in capsys.readouterr().err


def test_bag_export_import_topics(session: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "s.mcap"
    assert main(["bag", "export", str(session), "--out", str(bag)]) == 0
    assert "91 image" in capsys.readouterr().out
    assert main(["bag", "topics", str(bag)]) == 0
    assert "/odom\tnav_msgs/msg/Odometry\t301" in capsys.readouterr().out
    assert main(["bag", "import", str(bag), "--out", str(tmp_path / "imp"), "--image-topic",
                 "/camera/image/compressed", "--odom-topic", "/odom"]) == 0
    assert "91 frames" in capsys.readouterr().out
    rc = main(["bag", "export", str(session), "--out", str(bag)])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    rc = main(["bag", "import", str(bag), "--out", str(tmp_path / "imp2"), "--image-topic",
               "/nope", "--odom-topic", "/odom"])
    assert rc == 2 and "no topic /nope" in capsys.readouterr().err


def test_record_with_the_simulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("youbotloc.sim.camera")
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("recorder:\n  min_free_disk_mb: 0\n  stop_free_disk_mb: 0\n")
    out = tmp_path / "rec"
    assert main(["-c", str(cfg), "record", "--out", str(out), "--duration", "1",
                 "--quiet", "--quality", "80"]) == 0
    assert "finished, 30 frames" in capsys.readouterr().out
    meta = json.loads((out / "session.json").read_text())
    assert meta["config"]["recorder"]["jpeg_quality"] == 80
    rc = main(["-c", str(cfg), "record", "--out", str(out), "--duration", "1", "--quiet"])
    assert rc == 2 and "refusing to overwrite" in capsys.readouterr().err
    rc = main(["-c", str(cfg), "record", "--out", str(tmp_path / "r2"), "--duration", "1",
               "--drive", "fly"])
    assert rc == 2 and "--drive" in capsys.readouterr().err


def test_record_cli_finishes_cleanly_on_sigint(tmp_path: Path) -> None:
    """The real command, in a child process, on the simulator: Ctrl-C finishes the session."""
    import signal
    import subprocess
    import sys
    import time
    pytest.importorskip("youbotloc.sim.camera")
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("recorder:\n  min_free_disk_mb: 0\n  stop_free_disk_mb: 0\n")
    out = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-c", "from youbotloc.cli import run; run()",
                             "-c", str(cfg), "record", "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            f = out / "frames.csv"
            if f.exists() and f.read_bytes().count(b"\n") > 20:
                break
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.1)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 0, stderr
    assert "finished" in stdout
    meta = json.loads((out / "session.json").read_text())
    assert meta["state"] == "finished" and not (out / "RECORDING").exists()


@pytest.mark.parametrize("hidden", ["rosbags", "mcap"])
def test_bag_commands_without_the_bag_extra_say_how_to_install_it(
        session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch, hidden: str) -> None:
    bag = tmp_path / "s.mcap"
    assert main(["bag", "export", str(session), "--out", str(bag)]) == 0
    capsys.readouterr()
    monkeypatch.setitem(sys.modules, hidden, None)
    for args, what in ((["export", str(session), "--out", str(tmp_path / "t.mcap")],
                        "bag export"),
                       (["import", str(bag), "--out", str(tmp_path / "imp"), "--image-topic",
                         "/camera/image/compressed", "--odom-topic", "/odom"], "bag import"),
                       (["topics", str(bag)], "reading a bag")):
        assert main(["bag", *args]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"youbotloc bag: error: {what} needs {hidden}, which is not installed: "
                       "pip install 'youbotloc[bag]'"], err
    assert not (tmp_path / "t.mcap").exists() and not (tmp_path / "imp").exists()


def test_without_matplotlib_the_dataset_is_built_and_the_plot_skipped_in_one_line(
        session: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The plot is not the point of dataset build: one warning line, then the dataset."""
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    out = tmp_path / "ds"
    with caplog.at_level(logging.WARNING):
        rc = main(["dataset", "build", str(session), "--out", str(out), "--keep", "0:1",
                   "--image-size", "32x24"])
    assert rc == 0
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == [
        "the trajectory plot skipped: matplotlib is not installed (pip install "
        "'youbotloc[plot]')"]
    assert len(Dataset.open(out)) > 0
    assert "plot" not in json.loads((out / "manifest.json").read_text())
    assert not (out / "trajectory.png").exists()
