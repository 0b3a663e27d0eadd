from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from youbotloc.errors import ModelError
from youbotloc.model.io import META_KEY, STATE_KEY, ModelMeta, load_model, read_meta, save_model
from youbotloc.model.nets import build


def _meta(**kw: Any) -> ModelMeta:
    base = ModelMeta(architecture="cnn_bn", input_width=64, input_height=48,
                     arch_params={"pool": "global"}, yaw_encoding="cos_sin",
                     dataset_hash="ab" * 32, camera={"mode": "VGA", "eye": "left", "width": 672,
                                                      "height": 376},
                     arm_viewing_pose=(2.9, 0.6, -1.8, 3.2, 2.9), train={"epochs": 3})
    return dataclasses.replace(base, **kw)


def _saved(tmp_path: Path) -> tuple[Path, torch.nn.Module, ModelMeta]:
    meta = _meta()
    net = build(meta.architecture, {**meta.arch_params, "outputs": meta.outputs},
                meta.input_size).eval()
    p = save_model(tmp_path / "m.pt", net, meta)
    return p, net, meta


def test_round_trip_weights_and_metadata(tmp_path: Path) -> None:
    p, net, meta = _saved(tmp_path)
    loaded = load_model(p)
    assert not loaded.module.training
    x = torch.randn(2, 3, 48, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded.module(x), net(x))
    m = loaded.meta
    assert m.architecture == "cnn_bn" and m.yaw_encoding == "cos_sin" and m.outputs == 4
    assert m.camera["mode"] == "VGA" and m.arm_viewing_pose == meta.arm_viewing_pose
    assert m.label_units == {"x": "cm", "y": "cm", "yaw": "deg"}
    assert m.versions["torch"] == torch.__version__ and m.created
    assert read_meta(p) == m
    assert ModelMeta.from_json(m.to_json()) == m


def test_file_is_plain_weights(tmp_path: Path) -> None:
    p, _, _ = _saved(tmp_path)
    raw = torch.load(p, weights_only=True)
    assert set(raw) == {META_KEY, STATE_KEY}
    assert json.loads(raw[META_KEY])["format"] == "youbotloc-model"


def test_corrupt_truncated_and_foreign_files_are_refused(tmp_path: Path) -> None:
    p, _, _ = _saved(tmp_path)
    data = p.read_bytes()
    cases = {
        "truncated.pt": data[: len(data) // 2],
        "garbage.pt": b"\x00\x01not a model" * 100,
        "empty.pt": b"",
    }
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(ModelError):
            load_model(tmp_path / name)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(ModelError, match="not a youbotloc model"):
        load_model(tmp_path / "foreign.pt")
    torch.save(torch.nn.Linear(2, 2), tmp_path / "pickled_module.pt")  # needs unsafe pickle
    with pytest.raises(ModelError):
        load_model(tmp_path / "pickled_module.pt")
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_bad_metadata_is_refused(tmp_path: Path) -> None:
    p, net, meta = _saved(tmp_path)
    raw = torch.load(p, weights_only=True)

    def write(meta_json: str) -> Path:
        q = tmp_path / "bad.pt"
        torch.save({META_KEY: meta_json, STATE_KEY: raw[STATE_KEY]}, q)
        return q

    with pytest.raises(ModelError, match="JSON"):
        load_model(write("{not json"))
    doc = json.loads(meta.to_json())
    with pytest.raises(ModelError, match="newer"):
        load_model(write(json.dumps({**doc, "version": 99})))
    with pytest.raises(ModelError, match="not a youbotloc model"):
        load_model(write(json.dumps({**doc, "format": "other"})))
    with pytest.raises(ModelError, match="yaw encoding"):
        load_model(write(json.dumps({**doc, "yaw_encoding": "quaternion"})))
    with pytest.raises(ModelError, match="malformed"):
        load_model(write(json.dumps({k: v for k, v in doc.items() if k != "input_width"})))
    with pytest.raises(ModelError, match="implausible input size 100000x100000"):
        load_model(write(json.dumps({**doc, "input_width": 100000, "input_height": 100000})))
    # metadata that names another architecture than the weights are for
    other = dataclasses.replace(meta, architecture="thesis", arch_params={})
    with pytest.raises(ModelError, match="do not fit"):
        load_model(write(other.to_json()))


# One aspect-ratio bound (model.io.ASPECT_TOLERANCE) for training, evaluation and the runtime.
# The sizes are the ZED's modes and common sensors; whether each is the input's shape follows
# from their own ratios (336x188 is 1.787, 16:9 is 1.778, 16:10 is 1.6, 4:3 is 1.333).
_SAME_SHAPE = [(672, 376), (336, 188), (1280, 720), (2208, 1242), (1920, 1080)]
_OTHER_SHAPE = [(1280, 800), (640, 480), (752, 480), (376, 672)]


@pytest.mark.parametrize("size", _SAME_SHAPE + _OTHER_SHAPE)
def test_the_runtime_and_training_share_one_aspect_bound(size: tuple[int, int]) -> None:
    from youbotloc.config import TrainConfig
    from youbotloc.errors import UsageError
    from youbotloc.model.train import fit_input_size

    w, h = size
    same = size in _SAME_SHAPE
    model = _meta(input_width=336, input_height=188, camera={})  # no camera: aspect only
    cfg = TrainConfig(input_width=336, input_height=188)
    if same:
        model.check_frame(w, h)
        assert fit_input_size(cfg, size, auto=False) is cfg
    else:
        with pytest.raises(ModelError, match="aspect ratio"):
            model.check_frame(w, h)
        with pytest.raises(UsageError, match="does not match the dataset's images"):
            fit_input_size(cfg, size, auto=False)


def test_the_evaluation_refuses_by_the_same_bound(tmp_path: Path) -> None:
    from youbotloc.model.data import check_match
    from youbotloc.model.io import ASPECT_TOLERANCE

    class _Images:  # what check_match reads of a dataset
        camera: dict[str, Any] = {}
        root = tmp_path

        def __init__(self, size: tuple[int, int]) -> None:
            self.image_size = size

    model = _meta(input_width=336, input_height=188, camera={})
    for size in _SAME_SHAPE:
        check_match(model, _Images(size))  # type: ignore[arg-type]
    for size in _OTHER_SHAPE:
        with pytest.raises(ModelError, match="different aspect ratios"):
            check_match(model, _Images(size))  # type: ignore[arg-type]
    # the edges: 336/188 = 1.78723, so 2 % either way is 1.75149 .. 1.82298 (by hand)
    assert ASPECT_TOLERANCE == 0.02
    for w in (1752, 1822):
        check_match(model, _Images((w, 1000)))  # type: ignore[arg-type]
    for w in (1751, 1823):
        with pytest.raises(ModelError):
            check_match(model, _Images((w, 1000)))  # type: ignore[arg-type]
