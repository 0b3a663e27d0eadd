"""Networks are plugins of the registry's ``network`` kind: each built-in's ``Config`` is its
``arch_params`` schema, ``train.arch_params`` is checked with file/line/key messages, a network
from another package plugs in with one entry point, and model files round-trip."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import torch
import torch.nn as nn

from tests.fakes.entry_points import install
from youbotloc import registry
from youbotloc.config import loads_config
from youbotloc.errors import ConfigError, ModelError
from youbotloc.model import nets
from youbotloc.model.io import ModelMeta, load_model, read_meta, save_model


@dataclass(frozen=True)
class TinyConfig:
    """``arch_params`` of the third-party ``tiny`` network."""

    width: int = field(default=6, metadata={"min": 2, "max": 64})
    pool: str = "avg"


class TinyNet(nets.PoseNet):
    """A network from another package: one conv, global pooling, one dense layer."""

    Config = TinyConfig

    def __init__(self, outputs: int, width: int) -> None:
        super().__init__(outputs)
        self.trunk = nn.Sequential(nn.Conv2d(3, width, 3, stride=2), nn.ReLU(),
                                   nn.AdaptiveAvgPool2d(1))
        self.dense = nn.Sequential(nn.Flatten(), nn.Linear(width, width), nn.ReLU())
        self.fc_out = nn.Linear(width, outputs)

    @classmethod
    def from_config(cls, config: TinyConfig, input_size: tuple[int, int], outputs: int,
                    pretrained: bool) -> TinyNet:
        return cls(outputs, config.width)


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch) -> str:
    install(monkeypatch, "network", "tiny", f"{__name__}:TinyNet")
    return "tiny"


# the defaults as docs/model.md's table of architectures lists them
DOCUMENTED = {
    "thesis": {"filters": 64, "dense": [128, 64]},
    "cnn_bn": {"channels": [32, 64, 96, 128], "pool": "grid", "grid": [3, 4], "hidden": 256,
               "dropout": 0.3},
    "efficientnet_lite0": {"hidden": 256, "dropout": 0.2, "pretrained": True},
}


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_a_model_file_records_the_documented_defaults(name: str) -> None:
    assert nets.resolve_params(name, {}) == DOCUMENTED[name]


def test_the_hybrid_records_its_base_with_the_base_defaults() -> None:
    got = nets.resolve_params("hybrid", {"base": "thesis", "label_norm": False})
    assert got == {"base": "thesis", "base_params": DOCUMENTED["thesis"], "k": 3,
                   "temperature": 0.05, "blend": 0.0, "retrieval": "features", "mode": "soft",
                   "radius_m": 1.0, "radius_deg": 30.0, "bank_size": 0, "embed_dim": 0,
                   "tune": True, "label_norm": False}


def test_whole_floats_from_json_are_counts() -> None:
    assert nets.resolve_params("thesis", {"filters": 8.0}) == {"filters": 8, "dense": [128, 64]}
    with pytest.raises(ModelError, match=r"arch_params\.filters: expected an integer, got 8\.5"):
        nets.resolve_params("thesis", {"filters": 8.5})


@pytest.mark.parametrize(("name", "params", "yaw"), [
    ("thesis", {"filters": 4, "dense": [8, 8]}, "degrees"),
    ("cnn_bn", {"channels": [4, 8], "hidden": 8}, "cos_sin"),
    ("hybrid", {"base": "thesis", "base_params": {"filters": 4}, "mode": "rerank"}, "cos_sin"),
])
def test_a_model_file_round_trips_through_the_registry(tmp_path: Path, name: str,
                                                       params: dict[str, Any], yaw: str) -> None:
    outputs = 4 if yaw == "cos_sin" else 3
    recorded = nets.resolve_params(name, params)
    torch.manual_seed(1)
    net = nets.build(name, {**recorded, "outputs": outputs}, (48, 32)).eval()
    meta = ModelMeta(architecture=name, input_width=48, input_height=32, arch_params=recorded,
                     yaw_encoding=yaw)  # type: ignore[arg-type]
    path = save_model(tmp_path / "m.pt", net, meta)
    assert read_meta(path).arch_params == recorded
    loaded = load_model(path)
    assert type(loaded.module) is type(net)
    x = torch.randn(3, 3, 32, 48)
    with torch.no_grad():
        torch.testing.assert_close(loaded.module(x), net(x))


def test_train_arch_params_are_checked_with_file_line_and_key() -> None:
    cases = [
        ("train:\n  architecture: cnn_bn\n  arch_params:\n    pool: max\n",
         r"r\.yaml:4: train\.arch_params\.pool: expected one of 'grid', 'global', got 'max'"),
        ("train:\n  architecture: thesis\n  arch_params: {dense: [64, 0]}\n",
         r"r\.yaml:3: train\.arch_params\.dense\[1\]: must be >= 1, got 0"),
        ("train:\n  arch_params:\n    base: thesis\n    base_params:\n      filterz: 3\n",
         r"r\.yaml:5: train\.arch_params\.base_params\.filterz: unknown key "
         r"\(known keys: dense, filters\)"),
        ("train:\n  arch_params:\n    base: resnet\n",
         r"r\.yaml:3: train\.arch_params\.base: unknown network plugin 'resnet'"),
        ("train:\n  architecture: resnet\n",
         r"r\.yaml:2: train\.architecture: unknown network plugin 'resnet' \(available: "
         r"thesis, cnn_bn, efficientnet_lite0, hybrid\)"),
        ("train:\n  architecture: thesis\n  arch_params: {label_norm: 0}\n",
         r"r\.yaml:3: train\.arch_params\.label_norm: expected true or false, got 0"),
    ]
    for text, match in cases:
        with pytest.raises(ConfigError, match=match):
            nets.check_train_config(loads_config(text, "r.yaml"))
    nets.check_train_config(loads_config("train: {arch_params: {label_norm: false}}\n"))


def test_a_command_line_change_is_not_blamed_on_the_file() -> None:
    import dataclasses
    cfg = loads_config("train:\n  architecture: cnn_bn\n", "r.yaml")
    flag = dataclasses.replace(cfg.train, arch_params={"pool": "max"})
    with pytest.raises(ConfigError, match=r"^command line: train\.arch_params\.pool"):
        nets.check_train_config(cfg, flag)


def test_a_third_party_network_plugs_in_with_one_entry_point(
        tiny: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert tiny in nets.ARCHITECTURES and tiny not in registry.BUILTINS["network"]
    info = {i.name: i for i in registry.available("network")}[tiny]
    assert info.available and info.origin == "entry point"
    # its params are checked like a built-in's, in YAML and in code
    with pytest.raises(ConfigError, match=r"r\.yaml:3: train\.arch_params\.width: must be >= 2"):
        nets.check_train_config(loads_config(
            "train:\n  architecture: tiny\n  arch_params: {width: 1}\n", "r.yaml"))
    assert nets.resolve_params(tiny, {}) == {"width": 6, "pool": "avg"}
    # and it trains' way through the model file: built, saved, loaded by name
    torch.manual_seed(0)
    net = nets.build(tiny, {"width": 5, "outputs": 4}, (40, 24)).eval()
    assert isinstance(net, TinyNet) and net.fc_out.in_features == 5
    meta = ModelMeta(architecture=tiny, input_width=40, input_height=24,
                     arch_params=nets.resolve_params(tiny, {"width": 5}), yaw_encoding="cos_sin")
    loaded = load_model(save_model(tmp_path / "t.pt", net, meta))
    x = torch.randn(2, 3, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(loaded.module(x), net(x))
    # a hybrid may stand on it
    hybrid = nets.build("hybrid", {"base": tiny, "base_params": {"width": 3}}, (40, 24))
    assert isinstance(hybrid, nets.HybridNet) and isinstance(hybrid.base, TinyNet)
    # youbotloc plugins lists it
    from youbotloc.cli import main
    assert main(["plugins", "--kind", "network"]) == 0
    out = capsys.readouterr().out
    assert f"  {tiny:<18} ok           {__name__}:TinyNet  [entry point]" in out.splitlines()


def test_a_network_that_is_not_a_pose_net_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, "network", "plain", f"{__name__}:PlainNet")
    with pytest.raises(ModelError, match="'plain' built a Sequential, not a PoseNet"):
        nets.build("plain", {}, (32, 32))


class PlainNet(nets.NetworkPlugin):
    @classmethod
    def from_config(cls, config: Any, input_size: tuple[int, int], outputs: int,
                    pretrained: bool) -> nn.Module:
        return nn.Sequential(nn.Flatten())
