"""The recorder's doctor checks."""

from __future__ import annotations

import dataclasses

from youbotloc.config import default_config
from youbotloc.record import session as fmt
from youbotloc.record.doctor import doctor_checks


def _cfg(out, **kw):
    cfg = default_config()
    return dataclasses.replace(cfg, recorder=dataclasses.replace(cfg.recorder, out_dir=out,
                                                                 **kw))


def test_disk_ok_and_unfinished_sessions(tmp_path) -> None:
    checks = doctor_checks(_cfg(tmp_path / "sessions" / "deeper", min_free_disk_mb=0.0))
    assert [c.status for c in checks] == ["ok"]
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / fmt.MARKER_FILE).write_text("x")
    (tmp_path / "old" / fmt.FRAMES_FILE).write_text("")
    checks = doctor_checks(_cfg(tmp_path, min_free_disk_mb=0.0))
    assert checks[-1].status == "warn" and "old" in checks[-1].detail


def test_disk_too_small(tmp_path) -> None:
    checks = doctor_checks(_cfg(tmp_path, min_free_disk_mb=1e12))
    assert checks[0].status == "fail" and "need" in checks[0].detail
