"""``youbotloc doctor`` checks for recording: the session folder's disk and leftovers."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from youbotloc.config import Config
from youbotloc.doctor import Check
from youbotloc.record.session import unfinished_sessions


def doctor_checks(cfg: Config) -> list[Check]:
    """Free disk and write permission where sessions go; unfinished sessions found there."""
    rc = cfg.recorder
    out = Path(rc.out_dir)
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    checks: list[Check] = []
    if not os.access(probe, os.W_OK):
        checks.append(Check("recorder out_dir", "fail", f"{probe} is not writable",
                            "set recorder.out_dir to a folder this user can write"))
        return checks
    free_mb = shutil.disk_usage(probe).free / 2**20
    need = rc.min_free_disk_mb
    if free_mb < need:
        checks.append(Check("recorder disk", "fail",
                            f"{free_mb:.0f} MB free at {probe}, need {need:g} MB",
                            "free disk space or point recorder.out_dir at a bigger disk"))
    else:
        # VGA JPEG at 30 fps is about 2.5 MB/s; say how long the disk lasts
        hours = (free_mb - rc.stop_free_disk_mb) / 2.5 / 3600
        checks.append(Check("recorder disk", "ok",
                            f"{free_mb / 1024:.1f} GB free at {probe} (~{hours:.0f} h of VGA "
                            "at 30 fps)"))
    left = unfinished_sessions(out) if out.is_dir() else []
    if left:
        checks.append(Check("unfinished sessions", "warn",
                            ", ".join(str(p) for p in left[:5]),
                            "a recorder was killed; these still build with 'youbotloc dataset "
                            "build' (or delete them)"))
    return checks
