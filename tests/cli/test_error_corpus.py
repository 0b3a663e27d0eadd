"""Every command, fed the inputs that used to give tracebacks: exit 2, one line, nothing left.

The corpus comes from the trust-boundaries issue: read-only and full output folders,
non-finite and absurd numbers, sizes that cannot be allocated, and files that are not what
they claim to be. Each case runs the real command in-process and checks the exit status, that
the error is one ``youbotloc CMD: error: ...`` line with no traceback, and that the output it
was asked to write does not exist afterwards (nothing half-written).
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.fakes.pose_images import write_dataset
from youbotloc.cli import main

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sim.yaml"


def _mount_tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def ro_dir(tmp_path: Path) -> Iterator[Path]:
    """A folder nobody can write to: a read-only tmpfs as root, else mode 0555."""
    d = tmp_path / "ro"
    if _mount_tmpfs(d, "1m"):
        subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)
        yield d
        _umount(d)
    elif os.geteuid() != 0:
        d.mkdir()
        d.chmod(0o555)
        yield d
        d.chmod(0o755)
    else:
        pytest.skip("root without mount: cannot make a read-only folder")


@pytest.fixture
def full_dir(tmp_path: Path) -> Iterator[Path]:
    """A folder on a file system with no space left (a filled 256 KiB tmpfs; root only)."""
    d = tmp_path / "full"
    if not _mount_tmpfs(d, "256k"):
        pytest.skip("needs root and mount for a full file system")
    fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)
    yield d
    _umount(d)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("corpus") / "ds", n=120, width=64, height=48,
                         fps=5.0, speed=1.0,
                         pattern="train:8s,skip:1s,select:3s,skip:1s,test:4s,skip:1s",
                         kind="smooth")


@pytest.fixture(scope="module")
def model(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torch")
    from youbotloc.config.train import TrainConfig
    from youbotloc.model.train import train
    out = tmp_path_factory.mktemp("corpus_model") / "m.pt"
    train(dataset, out, TrainConfig(architecture="cnn_bn", input_width=48, input_height=36,
                                    batch_size=16, epochs=1, patience=1), progress=False)
    return out


def user_error(argv: list[str], capsys: pytest.CaptureFixture[str],
               absent: tuple[Path, ...] = ()) -> str:
    """Run; assert exit 2, one error line, no traceback, and none of ``absent`` exists."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err, err
    errors = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(errors) == 1, err
    for p in absent:
        assert not p.exists(), f"{p} left behind by {argv}"
    return errors[0]


# -- outputs that cannot be written --------------------------------------------------------

OUT_CASES: dict[str, Callable[[Path, Path, Path], list[str]]] = {
    "record": lambda out, ds, m: ["-c", str(EXAMPLE), "record", "--out", str(out / "s"),
                                  "--duration", "1", "--quiet"],
    "dataset build": lambda out, ds, m: ["dataset", "build", str(_session(ds)), "--out",
                                         str(out / "d"), "--no-plot"],
    "evaluate": lambda out, ds, m: ["evaluate", str(m), str(ds), "--out", str(out / "e"),
                                    "--no-plots"],
    "export": lambda out, ds, m: ["export", str(m), "--onnx", str(out / "m.onnx"),
                                  "--no-check"],
    "train": lambda out, ds, m: ["train", str(ds), "--out", str(out / "t.pt"), "--epochs",
                                 "1", "--arch", "cnn_bn", "--input-size", "48x36"],
}


def _session(_ds: Path) -> Path:
    return _SESSION[0]


_SESSION: list[Path] = []


@pytest.fixture(scope="module", autouse=True)
def _a_session(tmp_path_factory: pytest.TempPathFactory) -> None:
    from tests.fakes.record_world import record_fake
    _SESSION[:] = [Path(str(record_fake(tmp_path_factory.mktemp("corpus_s") / "s", 2.0)))]


@pytest.mark.parametrize("cmd", sorted(OUT_CASES))
def test_read_only_output(cmd: str, ro_dir: Path, dataset: Path, model: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    argv = OUT_CASES[cmd](ro_dir, dataset, model)
    user_error(argv, capsys)
    assert sorted(p.name for p in ro_dir.iterdir()) == []


@pytest.mark.parametrize("cmd", sorted(OUT_CASES))
def test_full_output(cmd: str, full_dir: Path, dataset: Path, model: Path,
                     capsys: pytest.CaptureFixture[str]) -> None:
    argv = OUT_CASES[cmd](full_dir, dataset, model)
    user_error(argv, capsys)
    assert sorted(p.name for p in full_dir.iterdir()) == ["filler"]


@pytest.mark.parametrize("flag", ["--summary", "--jsonl"])
def test_run_outputs_that_cannot_be_written(flag: str, ro_dir: Path, model: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["-c", str(EXAMPLE), "run", "--model", str(model), "--seconds", "0.5",
                "--no-fusion", flag, str(ro_dir / "x.json")], capsys)


# -- numbers ---------------------------------------------------------------------------------

@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_record_duration_must_be_finite(value: str, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["-c", str(EXAMPLE), "record", "--out", str(tmp_path / "s"), "--duration",
                value, "--quiet"], capsys, absent=(tmp_path / "s",))


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_run_seconds_must_be_finite(value: str, model: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["-c", str(EXAMPLE), "run", "--model", str(model), "--seconds", value,
                "--no-sinks"], capsys)


def test_absurd_drive_is_refused_before_recording(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["-c", str(EXAMPLE), "record", "--out", str(tmp_path / "s"), "--duration", "1",
                "--drive", "vel:1e9,0,0", "--quiet"], capsys, absent=(tmp_path / "s",))


# -- sizes that cannot be allocated ------------------------------------------------------------

@pytest.mark.parametrize("extra", [["--arch", "thesis", "--input-size", "32x18"],
                                   ["--arch", "cnn_bn", "--arch-params", '{"filters": 1e9}'],
                                   ["--arch", "cnn_bn", "--input-size", "100000x100000"]])
def test_train_sizes(extra: list[str], dataset: Path, tmp_path: Path,
                     capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["train", str(dataset), "--out", str(tmp_path / "m.pt"), "--epochs", "1",
                *extra], capsys, absent=(tmp_path / "m.pt",))


def test_dataset_image_size_too_large(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    user_error(["dataset", "build", str(_SESSION[0]), "--out", str(tmp_path / "d"),
                "--image-size", "100000x100000", "--no-plot"], capsys,
               absent=(tmp_path / "d",))


def test_model_file_with_absurd_input_size(model: Path, dataset: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import torch
    doc = torch.load(model, weights_only=True)
    meta = json.loads(doc["youbotloc_meta"])
    meta["input_width"] = meta["input_height"] = 100000
    doc["youbotloc_meta"] = json.dumps(meta)
    bad = tmp_path / "huge.pt"
    torch.save(doc, bad)
    user_error(["evaluate", str(bad), str(dataset), "--out", str(tmp_path / "e"),
                "--no-plots"], capsys, absent=(tmp_path / "e",))


# -- files that are not what they claim -------------------------------------------------------

@pytest.mark.parametrize("content", [b"", os.urandom(4096)])
@pytest.mark.parametrize("cmd", ["topics", "import"])
def test_bag_commands_on_a_broken_mcap(cmd: str, content: bytes, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "broken.mcap"
    bag.write_bytes(content)
    argv = ["bag", cmd, str(bag)]
    if cmd == "import":
        argv += ["--out", str(tmp_path / "s"), "--image-topic", "/img", "--odom-topic", "/odom"]
    user_error(argv, capsys, absent=(tmp_path / "s",))
