"""doctor's model check calls open_model, so it refuses exactly the files ``run`` refuses."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from tests.infer.conftest import make_model_file
from tests.infer.test_backends import BAD_META, onnx_with_escaping_data, onnx_with_meta
from youbotloc.config import Config, PluginSpec, default_config, load_config
from youbotloc.errors import ModelError
from youbotloc.infer.backends import open_model
from youbotloc.infer.doctor import model_checks

pytest.importorskip("onnxruntime")
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _cfg(model: Path, **camera: object) -> Config:
    cfg = default_config()
    return dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, model=model),
                               camera=PluginSpec("sim", dict(camera)))


@pytest.fixture(scope="module")
def model_pt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_model_file(tmp_path_factory.mktemp("m") / "tiny.pt")


@pytest.fixture(scope="module")
def good_onnx(model_pt: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from youbotloc.model.export import export_onnx
    return export_onnx(model_pt, tmp_path_factory.mktemp("onnx") / "good.onnx").path


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("YOUBOTLOC_CACHE", str(tmp_path / "cache"))


def test_missing_and_broken_model(tmp_path: Path) -> None:
    checks = model_checks(_cfg(tmp_path / "none.pt"))
    assert checks[0].status == "fail" and "youbotloc train" in checks[0].fix
    (tmp_path / "bad.pt").write_bytes(b"junk")
    assert model_checks(_cfg(tmp_path / "bad.pt"))[0].status == "fail"


def test_the_hint_for_an_onnx_path_trains_a_pt_and_exports_it(tmp_path: Path) -> None:
    fix = model_checks(_cfg(tmp_path / "lab.onnx"))[0].fix
    assert f"--out {tmp_path / 'lab.pt'}" in fix
    assert f"youbotloc export {tmp_path / 'lab.pt'} --onnx {tmp_path / 'lab.onnx'}" in fix


def test_the_example_config_uses_the_installed_model_path() -> None:
    cfg = load_config(EXAMPLES / "youbot.yaml")
    assert str(cfg.runtime.model) == "/var/lib/youbotloc/models/model.pt"  # what install.sh
    deploy = load_config(EXAMPLES.parent / "deploy" / "robot.yaml")    # writes
    assert cfg.runtime.model == deploy.runtime.model


def test_good_model_and_camera_mismatch(model_pt: Path) -> None:
    checks = {c.name: c for c in model_checks(_cfg(model_pt, mode="sim"))}
    assert all(c.status == "ok" for c in checks.values()), checks
    assert f"sha256 {open_model(model_pt).short_hash}" in checks[f"model {model_pt}"].detail
    checks = {c.name: c for c in model_checks(_cfg(model_pt, mode="HD720"))}
    assert checks["model matches camera"].status == "fail"
    assert "HD720" in checks["model matches camera"].detail


def _doctor_and_run(path: Path) -> tuple[str, str, str | None]:
    c = model_checks(_cfg(path))[0]
    try:
        open_model(path, device="cpu")
        ran = None
    except ModelError as err:
        ran = str(err)
    return c.status, c.detail, ran


@pytest.mark.parametrize("case", sorted(BAD_META))
def test_doctor_fails_what_run_refuses(good_onnx: Path, tmp_path: Path, case: str) -> None:
    bad = onnx_with_meta(good_onnx, tmp_path / "bad.onnx", **BAD_META[case][0])
    status, detail, ran = _doctor_and_run(bad)
    assert ran is not None and status == "fail" and detail == ran


def test_doctor_fails_external_data_outside_the_folder(good_onnx: Path, tmp_path: Path) -> None:
    status, detail, ran = _doctor_and_run(onnx_with_escaping_data(good_onnx, tmp_path))
    assert ran is not None and status == "fail" and detail == ran and "outside" in detail


def test_doctor_passes_what_run_accepts(good_onnx: Path) -> None:
    status, _, ran = _doctor_and_run(good_onnx)
    assert ran is None and status == "ok"
