"""The bad inputs of the probe round through the real command, in this process.

Each case of :mod:`tests.fakes.bad_inputs` must end as it says: refused with exit 2, one
``youbotloc CMD: error: ...`` line naming the problem, no traceback and nothing half-written,
or handled (exit 0, the problem counted in the output). ``bench/probe_inputs.py`` runs the same
cases as separate processes with a time limit and prints the table of docs/faults.md.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fakes.bad_inputs import GROUPS, Case, build_cases, error_line, verdict
from youbotloc.cli import main


@pytest.fixture(scope="module")
def ro_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path | None]:
    """A read-only folder: a read-only tmpfs as root, mode 0555 otherwise, else none."""
    d = tmp_path_factory.mktemp("ro")
    if os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(d)],
                           capture_output=True)
        yield d if r.returncode == 0 else None
        if r.returncode == 0:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)
    else:
        d.chmod(0o555)
        yield d
        d.chmod(0o755)


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory, ro_dir: Path | None) -> list[Case]:
    return build_cases(tmp_path_factory.mktemp("bad"), ro_dir=ro_dir)


@pytest.mark.parametrize("group", GROUPS)
def test_every_bad_input_is_refused_cleanly_or_handled(
        group: str, cases: list[Case], capsys: pytest.CaptureFixture[str]) -> None:
    failed = []
    mine = [c for c in cases if c.group == group and not c.owner]
    assert mine, group
    for case in mine:
        capsys.readouterr()
        rc = main(case.argv)
        out, err = capsys.readouterr()
        why = verdict(case, rc, out, err)
        if why:
            failed.append(f"{case.name}: {why}")
        elif rc == 2:
            assert "\n" not in error_line(err)
    assert not failed, "\n".join(failed)


def test_sigterm_during_an_import_leaves_nothing_behind(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    """SIGTERM in the middle of writing (here: at the 10th frame) ends like Ctrl-C: the
    staged folder is removed, an old dataset at --out stays whole, exit 143."""
    from tests.fakes.bad_inputs import write_frames, write_poses_csv
    from youbotloc.dataset import format as dfmt
    frames = tmp_path / "frames"
    write_frames(frames, 30)
    poses = write_poses_csv(tmp_path / "poses.csv", 30)
    argv = ["dataset", "import", str(frames), "--poses", str(poses), "--fps", "5",
            "--no-plot", "--out", str(tmp_path / "ds")]
    assert main(argv) == 0
    before = sorted(p.name for p in (tmp_path / "ds" / "images").iterdir())
    real = dfmt.DatasetWriter.add_image
    calls = []

    def add_image(self: dfmt.DatasetWriter, *a: object, **k: object) -> str:
        calls.append(1)
        if len(calls) == 10:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(self, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(dfmt.DatasetWriter, "add_image", add_image)
    capsys.readouterr()
    assert main([*argv, "--overwrite"]) == 143
    assert "terminated" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "frames", "poses.csv"]
    assert sorted(p.name for p in (tmp_path / "ds" / "images").iterdir()) == before
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_record_with_the_wrong_shim_key_refuses_to_start(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    """It used to record a whole session with 0 base samples and exit 0."""
    from tests.fakes.record_world import FakeBase, FakeWorld
    from youbotloc.clock import MonotonicClock
    from youbotloc.drivers.shim import ShimServer, load_key, write_key
    ours, theirs = write_key(tmp_path / "a.key"), write_key(tmp_path / "b.key")
    srv = ShimServer(FakeBase(FakeWorld()), None, clock=MonotonicClock(), key=load_key(ours),
                     port=0, rate_hz=100)
    with srv:
        cfg = tmp_path / "robot.yaml"
        cfg.write_text(f"base:\n  plugin: shim\n  params: {{port: {srv.address[1]}, key: "
                       f"{theirs}, read_timeout_s: 0.3}}\ntimesync:\n  remote: none\n"
                       "recorder:\n  min_free_disk_mb: 0\n")
        rc = main(["-c", str(cfg), "record", "--out", str(tmp_path / "s"), "--duration", "1",
                   "--quiet", "--no-arm"])
    err = capsys.readouterr().err
    assert rc == 2, err
    line = error_line(err)
    assert "the base gives no sample" in line and "same key file" in line
    assert not (tmp_path / "s").exists()
    assert srv.stats.rejected.get("mac", 0) >= 1
