from __future__ import annotations

import dataclasses
from pathlib import Path

from youbotloc.config import PluginSpec, default_config
from youbotloc.model.doctor import doctor_checks


def _cfg(model: Path, **camera: object):  # type: ignore[no-untyped-def]
    cfg = default_config()
    return dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, model=model),
                               camera=PluginSpec("sim", dict(camera)))


def test_missing_and_broken_model(tmp_path: Path) -> None:
    checks = doctor_checks(_cfg(tmp_path / "none.pt"))
    assert checks[0].status == "fail" and "youbotloc train" in checks[0].fix
    (tmp_path / "bad.pt").write_bytes(b"junk")
    assert doctor_checks(_cfg(tmp_path / "bad.pt"))[0].status == "fail"


def test_good_model_and_camera_mismatch(tiny_model: Path) -> None:
    checks = {c.name: c for c in doctor_checks(_cfg(tiny_model))}
    assert all(c.status == "ok" for c in checks.values()), checks
    checks = {c.name: c for c in doctor_checks(_cfg(tiny_model, mode="HD720"))}
    assert checks["model matches camera"].status == "fail"
    assert "HD720" in checks["model matches camera"].detail
