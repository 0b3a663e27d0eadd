"""Probe: every bad input of the probe round through the real command, one process each.

Runs each case of :mod:`tests.fakes.bad_inputs` as ``python -m youbotloc ...`` with a time
limit (a hang is a failure), and checks what it must do: exit 2 with one
``youbotloc CMD: error: ...`` line, no traceback and nothing half-written, or, for an input
that is handled rather than refused, exit 0 with the problem counted. It also sends SIGTERM
to a ``dataset import`` while it writes (the staged folder must go, the old dataset stay
whole) and records with the wrong shim key. It prints one table row per case: the verdict,
the exit status, the wall time, the child's peak memory and its error line.

    PYTHONPATH=$PWD .venv/bin/python bench/probe_inputs.py            # about a minute
    PYTHONPATH=$PWD .venv/bin/python bench/probe_inputs.py --big      # + 16000 px PNGs
    PYTHONPATH=$PWD .venv/bin/python bench/probe_inputs.py --model    # + run --map FIFO
                                                                      #   (trains a tiny model)

Exit status 1 when a case this change owns fails (cases the lead's change makes pass are
marked ``lead`` and reported, not counted).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fakes.bad_inputs import (  # noqa: E402
    GROUPS,
    Case,
    build_cases,
    error_line,
    verdict,
    write_frames,
    write_poses_csv,
)

LIMIT_S = 60.0


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("YOUBOTLOC_CACHE", tempfile.mkdtemp(prefix="probe-cache-"))
    return env


def run(argv: list[str], limit_s: float = LIMIT_S) -> tuple[int | None, str, str, float,
                                                            float]:
    """``(exit status or None when killed for the time limit, stdout, stderr, seconds,
    peak RSS in MB)`` of one ``python -m youbotloc`` process (its own rusage, by wait4)."""
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "youbotloc", *argv], stdout=fo,
                                stderr=fe, env=_env(), text=True)
        rc: int | None = None
        rss = 0.0
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                rc = os.waitstatus_to_exitcode(status)
                rss = ru.ru_maxrss / 1024
                break
            if time.monotonic() - t0 > limit_s:
                proc.kill()
                os.wait4(proc.pid, 0)
                break
            time.sleep(0.01)
        proc.returncode = rc if rc is not None else -9  # reaped here, not by Popen
        dt = time.monotonic() - t0
        fo.seek(0)
        fe.seek(0)
        return rc, fo.read(), fe.read(), dt, rss


def _mount_read_only(d: Path) -> bool:
    if os.geteuid() != 0:
        d.chmod(0o555)
        return True
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(d)],
                       capture_output=True)
    return r.returncode == 0


def _train_tiny_model(ws: Path) -> Path:
    from tests.fakes.pose_images import write_dataset
    ds = write_dataset(ws / "model-ds", n=60, width=64, height=48, fps=5.0, speed=1.0,
                       pattern="train:6s,skip:1s,select:2s,skip:1s,test:2s,skip:1s",
                       kind="smooth")
    m = ws / "model.pt"
    rc, _, err, _, _ = run(["train", str(ds), "--out", str(m), "--epochs", "1", "--arch",
                            "cnn_bn", "--input-size", "48x36"], 300)
    if rc != 0:
        raise SystemExit(f"could not train the probe's model: {error_line(err)}")
    return m


def sigterm_case(ws: Path, n: int = 1500) -> tuple[str, str, str]:
    """SIGTERM while ``dataset import`` writes ``n`` frames over an existing dataset."""
    frames = ws / "sigterm-frames"
    write_frames(frames, n)
    poses = write_poses_csv(ws / "sigterm-poses.csv", n)
    out = ws / "sigterm-ds"
    argv = ["dataset", "import", str(frames), "--poses", str(poses), "--fps", "5",
            "--no-plot", "--out", str(out)]
    rc, *_ = run(argv, 300)
    if rc != 0:
        return "FAIL", "setup import failed", ""
    before = sorted(p.name for p in (out / "images").iterdir())
    proc = subprocess.Popen([sys.executable, "-m", "youbotloc", *argv, "--overwrite"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(),
                            text=True)
    partial = None
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end and partial is None and proc.poll() is None:
        partial = next((p for p in ws.iterdir() if p.name.startswith(".sigterm-ds.partial")),
                       None)
        time.sleep(0.005)
    while partial is not None and time.monotonic() < t_end and proc.poll() is None:
        if (partial / "images").is_dir() and len(os.listdir(partial / "images")) >= n // 10:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    left = [p.name for p in ws.iterdir() if p.name.startswith(".sigterm-ds.")]
    after = sorted(p.name for p in (out / "images").iterdir()) if out.is_dir() else []
    ok = proc.returncode == 143 and not left and after == before
    why = (f"exit {proc.returncode}, left behind {left or 'nothing'}, old dataset "
           f"{'whole' if after == before else 'CHANGED'}")
    return ("ok" if ok else "FAIL"), why, error_line(err)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--big", action="store_true", help="also four 16000x16000 PNGs")
    ap.add_argument("--model", action="store_true",
                    help="train a tiny model for the cases that reach the map after it")
    ap.add_argument("--keep", action="store_true", help="keep the workspace")
    args = ap.parse_args()
    ws = Path(tempfile.mkdtemp(prefix="probe-inputs-"))
    ro = ws / "ro"
    ro.mkdir()
    have_ro = _mount_read_only(ro)
    try:
        model = _train_tiny_model(ws) if args.model else None
        cases: list[Case] = build_cases(ws / "cases", ro_dir=ro if have_ro else None,
                                        model=model, big=args.big, bomb_bytes=2 << 30)
        print("| case | group | verdict | exit | s | peak MB | what it said |")
        print("|---|---|---|---|---|---|---|")
        failed = 0
        by_group = sorted(cases, key=lambda c: GROUPS.index(c.group))
        for case in by_group:
            rc, out, err, dt, rss = run(case.argv)
            why = verdict(case, rc, out, err)
            mark = "ok" if why is None else ("lead" if case.owner else "FAIL")
            failed += mark == "FAIL"
            said = why or next((ln for ln in (out + err).splitlines()
                                if case.expect and case.expect in ln), error_line(err))
            said = said.replace(str(ws), "WS").replace("|", "/")[:150]
            print(f"| {case.name} | {case.group} | {mark} | {rc} | {dt:.1f} | {rss:.0f} | "
                  f"{said} |", flush=True)
        mark, why, said = sigterm_case(ws / "cases")
        failed += mark == "FAIL"
        print(f"| sigterm-during-import | signals | {mark} | 143 | | | {why}: "
              f"{said.replace(str(ws), 'WS')} |")
        print(f"\n{len(by_group) + 1} cases, {failed} failed"
              + ("" if have_ro else "; no read-only folder (not root, or no mount)"))
        return 1 if failed else 0
    finally:
        if have_ro and os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(ro)], capture_output=True)
        if not args.keep:
            shutil.rmtree(ws, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
