"""``youbotloc doctor`` runs each configured plugin's own ``doctor_checks`` hook."""

from __future__ import annotations

from typing import Any, ClassVar

import pytest

from tests.fakes.entry_points import install
from youbotloc.cli import doctor, main
from youbotloc.config import Config, PluginSpec, loads_config
from youbotloc.doctor import Check
from youbotloc.interfaces import Camera, PoseSink


class HookCamera(Camera):
    """A camera plugin whose hook says what it was called with."""

    calls: ClassVar[list[tuple[str, str, Any]]] = []

    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
        cls.calls.append((kind, spec.plugin, cfg.source.name))
        return [Check(f"{kind} lens cap", "fail", f"still on ({spec.params['lens']})",
                      "take it off")]


class BrokenHookSink(PoseSink):
    @classmethod
    def doctor_checks(cls, kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
        raise RuntimeError("the hook tripped")


def test_a_third_party_plugin_hook_runs_with_its_section(
        monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, "camera", "hookcam", f"{__name__}:HookCamera")
    HookCamera.calls.clear()
    cfg = loads_config("base: {plugin: tmcl_serial, params: {transport: {port: /dev/ttyNOPE9}}}\n"
                       "camera: {plugin: hookcam, params: {lens: left}}\n", "robot.yaml")
    checks = doctor.device_checks(cfg)
    assert HookCamera.calls == [("camera", "hookcam", "robot.yaml")]
    assert [(c.name, c.status, c.detail) for c in checks if "lens" in c.name] == [
        ("camera lens cap", "fail", "still on (left)")]


def test_the_doctor_command_prints_hook_checks_and_fails(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    install(monkeypatch, "camera", "hookcam", f"{__name__}:HookCamera")
    monkeypatch.setattr(doctor, "PROVIDERS", ["youbotloc.cli.doctor:config_checks",
                                              "youbotloc.cli.doctor:device_checks"])
    cfg = tmp_path / "robot.yaml"
    cfg.write_text("base: {plugin: nosuchbase}\ncamera: {plugin: hookcam, params: {lens: x}}\n")
    assert main(["-c", str(cfg), "doctor"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("[FAIL] base plugin nosuchbase: unknown base plugin 'nosuchbase'")
    assert out[2] == f"       fix: {doctor.INSTALL_FIX}"
    assert "[FAIL] camera lens cap: still on (x)" in out
    assert "       fix: take it off" in out
    assert out[-1] == "2 check(s) failed"


def test_a_sink_hook_that_raises_is_one_failed_check(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, "sink", "broken", f"{__name__}:BrokenHookSink")
    cfg = loads_config("sinks:\n  - {plugin: jsonl}\n  - {plugin: broken}\n")
    assert doctor.sink_hook_checks(cfg) == [
        Check("sinks[1] plugin broken", "fail",
              "the plugin's doctor check itself failed: the hook tripped")]


def test_a_plugin_that_does_not_load_has_no_hook_checks() -> None:
    cfg = loads_config("base: {plugin: nosuchbase}\n")
    assert doctor.plugin_checks("base", "base", cfg.base, cfg) == []
    (load,) = [c for c in doctor.config_checks(cfg) if c.name == "base plugin nosuchbase"]
    assert load.status == "fail" and load.fix == doctor.INSTALL_FIX


#: the plugin classes that live in files of other streams get their hooks when the branches
#: are merged (the hook code is in the doctor stream's report); until then these are expected
#: to fail, and strictly: once a hook is there, remove its mark


@pytest.mark.parametrize(("kind", "plugin", "module", "fn"), [
    ("base", "shim", "youbotloc.drivers.shim.client", "shim_link_checks"),
    ("arm", "shim", "youbotloc.drivers.shim.client", "shim_link_checks"),
    ("base", "ros2", "youbotloc.drivers.ros2", "ros2_link_checks"),
    ("arm", "ros2", "youbotloc.drivers.ros2", "ros2_link_checks"),
    pytest.param("base", "tmcl_serial", "youbotloc.drivers.doctor", "serial_link_checks"),
    pytest.param("arm", "tmcl_serial", "youbotloc.drivers.doctor", "serial_link_checks"),
    pytest.param("base", "tmcl_can", "youbotloc.drivers.doctor", "can_link_checks"),
    pytest.param("arm", "tmcl_can", "youbotloc.drivers.doctor", "can_link_checks"),
    pytest.param("base", "ethercat", "youbotloc.drivers.doctor", "ethercat_link_checks"),
    pytest.param("arm", "ethercat", "youbotloc.drivers.doctor", "ethercat_link_checks"),
    pytest.param("base", "sim", "youbotloc.sim.doctor", "sim_checks"),
    pytest.param("arm", "sim", "youbotloc.sim.doctor", "sim_checks"),
    pytest.param("camera", "sim", "youbotloc.sim.doctor", "sim_checks"),
])
def test_each_built_in_plugin_runs_its_checks_through_its_hook(
        monkeypatch: pytest.MonkeyPatch, kind: str, plugin: str, module: str, fn: str) -> None:
    import importlib
    calls: list[tuple[str, str]] = []

    def checks(section: str, spec: PluginSpec, cfg: Config) -> list[Check]:
        calls.append((section, spec.plugin))
        return [Check(f"{section} {spec.plugin} link", "ok")]
    monkeypatch.setattr(importlib.import_module(module), fn, checks)
    cfg = loads_config(f"{kind}: {{plugin: {plugin}}}\n")
    spec = getattr(cfg, kind)
    assert doctor.plugin_checks(kind, kind, spec, cfg) == [Check(f"{kind} {plugin} link", "ok")]
    assert calls == [(kind, plugin)]
