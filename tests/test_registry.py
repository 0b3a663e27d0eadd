"""Plugin registry: built-ins, entry points from a separately installed distribution, errors."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from youbotloc import extras, registry
from youbotloc.config import PluginSpec, Source, loads_config
from youbotloc.drivers.camera.base import ThreadedCamera
from youbotloc.errors import ConfigError, PluginError
from youbotloc.interfaces import Camera, CameraStats, PoseSink
from youbotloc.registry import DeviceContext
from youbotloc.types import Frame, PoseEstimate


def test_unknown_kind_and_name() -> None:
    with pytest.raises(PluginError, match="unknown plugin kind"):
        registry.names("toaster")
    with pytest.raises(PluginError, match=r"unknown camera plugin 'nope' \(available: .*sim"):
        registry.load("camera", "nope")


def test_missing_module_is_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTINS["camera"], "ghost", "youbotloc_ghost_mod:Cam")
    infos = {i.name: i for i in registry.available("camera")}
    assert not infos["ghost"].available
    assert "youbotloc_ghost_mod" in infos["ghost"].reason


def test_missing_sdk_names_the_extra(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    (tmp_path / "needs_soem.py").write_text("import pysoem_not_here as pysoem\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(extras.EXTRAS, "pysoem_not_here", "ethercat")
    monkeypatch.setitem(registry.BUILTINS["base"], "soemtest", "needs_soem:X")
    with pytest.raises(PluginError, match=r"pip install 'youbotloc\[ethercat\]'"):
        registry.load("base", "soemtest")


@dataclass(frozen=True)
class _EchoConfig:
    gain: float = field(default=1.0, metadata={"gt": 0})


class _Echo(PoseSink):
    Config = _EchoConfig

    def __init__(self, config: _EchoConfig, ctx: DeviceContext) -> None:
        self.config, self.ctx = config, ctx

    def publish(self, pose: PoseEstimate) -> None:
        pass


class _DuckCamera:
    """Has a camera's methods but is no :class:`Camera`: nothing declares its events."""

    def __init__(self, config: None, ctx: DeviceContext) -> None:
        self.ctx = ctx

    def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> None:
        return None


def test_a_device_that_does_not_implement_its_interface_is_refused_where_it_is_made(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # one check, when the plugin is loaded: callers then use the interface without asking
    monkeypatch.setitem(registry.BUILTINS["camera"], "duck", f"{__name__}:_DuckCamera")
    with pytest.raises(PluginError, match=r"camera plugin 'duck' .*_DuckCamera\) does not "
                       r"implement youbotloc\.interfaces\.Camera"):
        registry.load_device("camera", "duck")
    cfg = loads_config("camera:\n  plugin: duck\n", "r.yaml")
    with pytest.raises(ConfigError, match=r"r\.yaml:2: camera\.plugin: .*does not implement"):
        registry.create("camera", cfg.camera, DeviceContext(cfg))
    info = {i.name: i for i in registry.available("camera")}["duck"]
    assert not info.available and "does not implement" in info.reason


def test_a_camera_gets_the_interface_defaults_for_events_and_end_of_stream() -> None:
    class Bare(Camera):
        def latest(self, timeout_s: float = 1.0, *, newer_than: int = -1) -> Frame | None:
            return None

        @property
        def stats(self) -> CameraStats:
            return CameraStats()

    cam = Bare()
    assert cam.pop_events() == [] and cam.finished is False and Bare.reports_events is False
    assert ThreadedCamera.reports_events is True


def test_create_checks_params_with_file_and_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTINS["sink"], "echo", f"{__name__}:_Echo")
    cfg = loads_config("sinks:\n  - plugin: echo\n    params:\n      gain: -2\n", "r.yaml")
    ctx = DeviceContext(cfg)
    with pytest.raises(ConfigError, match=r"r\.yaml:4: sinks\[0\]\.params\.gain: must be > 0"):
        registry.create_sinks(ctx)
    cfg = loads_config("sinks:\n  - plugin: echo\n    params: {gain: 3}\n", "r.yaml")
    (sink,) = registry.create_sinks(DeviceContext(cfg))
    assert isinstance(sink, _Echo) and sink.config.gain == 3.0
    bad = loads_config("sinks:\n  - plugin: echo\n    params: {gian: 3}\n", "r.yaml")
    with pytest.raises(ConfigError, match=r"sinks\[0\]\.params\.gian: unknown key"):
        registry.create_sinks(DeviceContext(bad))


def test_the_kinds_are_devices_networks_and_feature_kinds() -> None:
    assert registry.KINDS == ("base", "arm", "camera", "sink", "network", "features")
    assert set(registry.BUILTINS) == set(registry.KINDS)
    assert set(registry.names("network")) >= {"thesis", "cnn_bn", "efficientnet_lite0", "hybrid"}
    assert registry.names("features")[:3] == ["orb", "sift", "akaze"]
    with pytest.raises(PluginError, match="not a device kind"):
        registry.create("network", PluginSpec("thesis"), DeviceContext())


def test_listing_the_names_imports_no_plugin() -> None:
    code = ("import sys; from youbotloc import registry; "
            "[registry.names(k) for k in registry.KINDS]; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'cv2') "
            "or m.startswith(('youbotloc.model', 'youbotloc.localize', 'youbotloc.drivers'))))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, cwd=Path(__file__).resolve().parents[1]).stdout
    assert out.strip() == "[]"


def test_configure_names_the_keys_a_section_uses(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTINS["network"], "echo", f"{__name__}:_Echo")
    src = Source.from_text("train:\n  architecture: echo\n  arch_params: {gain: -1}\n", "t.yaml")
    keys = {"name_key": "architecture", "params_key": "arch_params"}
    with pytest.raises(ConfigError, match=r"t\.yaml:3: train\.arch_params\.gain: must be > 0"):
        registry.configure("network", "echo", {"gain": -1}, src, ("train",), **keys)
    with pytest.raises(ConfigError, match=r"t\.yaml:2: train\.architecture: unknown network "
                                          r"plugin 'ohce'"):
        registry.configure("network", "ohce", {}, src, ("train",), **keys)
    cls, cfg = registry.configure("network", "echo", {"gain": 2}, src, ("train",), **keys)
    assert cls is _Echo and cfg == _EchoConfig(2.0)


def test_unknown_plugin_in_config_names_the_line() -> None:
    cfg = loads_config("name: x\ncamera:\n  plugin: zedd\n", "r.yaml")
    with pytest.raises(ConfigError, match=r"r\.yaml:3: camera\.plugin: .*unknown camera plugin"):
        registry.create("camera", cfg.camera, DeviceContext(cfg))


def test_shared_objects_are_made_once() -> None:
    ctx = DeviceContext()
    made: list[int] = []

    def make() -> object:
        made.append(1)
        return object()

    a = ctx.shared("w", make)
    b = ctx.shared("w", make)
    assert a is b and made == [1]
    assert ctx.peek("w") is a and ctx.peek("other") is None


@pytest.fixture(scope="module")
def external_dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build and install a separate distribution that only declares an entry point."""
    src = tmp_path_factory.mktemp("extcam_src")
    (src / "extcam_pkg").mkdir()
    (src / "extcam_pkg" / "__init__.py").write_text(textwrap.dedent("""\
        from dataclasses import dataclass

        from youbotloc.interfaces import Camera, CameraStats

        @dataclass(frozen=True)
        class Config:
            fps: float = 5.0

        class ExtCam(Camera):
            Config = Config

            def __init__(self, config, ctx):
                self.config = config

            def latest(self, timeout_s=1.0, *, newer_than=-1):
                return None

            @property
            def stats(self):
                return CameraStats()
        """))
    (src / "pyproject.toml").write_text(textwrap.dedent("""\
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "youbotloc-extcam-test"
        version = "1.0"

        [project.entry-points."youbotloc.camera"]
        extcam = "extcam_pkg:ExtCam"

        [tool.setuptools]
        packages = ["extcam_pkg"]
        """))
    target = tmp_path_factory.mktemp("extcam_site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--no-build-isolation", "--no-index", "--target", str(target), str(src)],
                   check=True, capture_output=True)
    return target


def test_external_plugin_found_by_entry_point_alone(external_dist: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(external_dist))
    import importlib

    importlib.invalidate_caches()
    assert "extcam" in registry.names("camera")
    assert "extcam" not in registry.BUILTINS["camera"]
    info = {i.name: i for i in registry.available("camera")}["extcam"]
    assert info.available and info.origin == "youbotloc-extcam-test"
    cfg = loads_config("camera:\n  plugin: extcam\n  params: {fps: 12}\n", "r.yaml")
    cam = registry.create("camera", cfg.camera, DeviceContext(cfg))
    assert type(cam).__name__ == "ExtCam" and cam.config.fps == 12.0
    # and the CLI lists it
    from youbotloc.cli import main

    assert main(["plugins", "--kind", "camera"]) == 0


def test_plugin_spec_requires_name() -> None:
    with pytest.raises(ConfigError, match="must not be empty"):
        loads_config("camera:\n  plugin: ''\n", "r.yaml")
    assert PluginSpec("sim").params == {}


def test_a_camera_says_whether_it_waits_for_its_consumer(tmp_path: Path) -> None:
    from youbotloc.clock import MonotonicClock
    from youbotloc.record.replay import ReplayCamera

    ctx = DeviceContext(clock=MonotonicClock())
    live = ReplayCamera(ReplayCamera.Config(path=tmp_path), ctx)
    held = ReplayCamera(ReplayCamera.Config(path=tmp_path, realtime=False), ctx)
    assert not live.waits_for_consumer and held.waits_for_consumer
    assert PoseSink.dropped == 0
