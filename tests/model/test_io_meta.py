"""ModelMeta: the one metadata type, valid by construction; read without torch."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from youbotloc.errors import ModelError
from youbotloc.model.io import ModelMeta

GOOD = {"format": "youbotloc-model", "version": 1, "architecture": "thesis",
        "input_width": 64, "input_height": 36, "mean": [0.5, 0.5, 0.5], "std": [0.25, 0.25, 0.25],
        "yaw_encoding": "cos_sin", "label_frame": "base",
        "label_units": {"x": "cm", "y": "cm", "yaw": "deg"},
        "camera": {"mode": "VGA", "eye": "left", "width": 672, "height": 376},
        "arm_viewing_pose": [2.9, 0.6, -1.8, 3.2, 2.9],
        "camera_in_base": [1, 0, 0, 0.1, 0, 1, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 1]}


def test_a_good_document_round_trips() -> None:
    m = ModelMeta.from_dict(GOOD, "m.pt")
    assert (m.input_width, m.input_height, m.outputs) == (64, 36, 4)
    assert m.mean == (0.5, 0.5, 0.5) and m.camera_in_base is not None
    assert ModelMeta.from_json(m.to_json()) == m
    older = {k: v for k, v in GOOD.items() if k not in ("label_frame", "camera_in_base")}
    assert ModelMeta.from_dict(older).label_frame == "camera"  # defaults fill what is missing


def test_a_newer_model_version_asks_for_an_upgrade() -> None:
    # version=99 with yaw_encoding="bogus" used to be accepted
    for doc in ({**GOOD, "version": 2}, {**GOOD, "version": 99, "yaw_encoding": "bogus"},
                {**GOOD, "version": 2, "input_width": "a new kind of size", "map": {}}):
        with pytest.raises(ModelError, match=r"m.onnx: model format version \d+ is newer than "
                                             r"this youbotloc reads \(1\); upgrade youbotloc"):
            ModelMeta.from_dict(doc, "m.onnx")


BAD = [  # (change, what the message says)
    ({"format": "not-youbotloc"}, "not a youbotloc model"),
    ({"format": None}, "not a youbotloc model"),
    ({"version": 0}, "version 0 is not a positive integer"),
    ({"version": "1"}, "version '1' is not a positive integer"),
    ({"version": True}, "version True is not a positive integer"),
    ({"yaw_encoding": "bogus"}, "unknown yaw encoding 'bogus'"),
    ({"label_frame": "moon"}, "unknown label_frame 'moon'"),
    ({"mean": [math.nan, 0.5, 0.5]}, "mean must be finite"),
    ({"mean": [0.5, 0.5]}, "mean needs 3 values"),
    ({"mean": ["0.5", 0.5, 0.5]}, "mean must be finite numbers"),
    ({"std": [0.2, math.inf, 0.2]}, "std must be finite"),
    ({"std": [0.2, 0.0, 0.2]}, "std must be positive"),
    ({"std": 0.2}, "std must be a list"),
    ({"input_width": 8193}, "implausible input size 8193x36"),
    ({"input_height": 100000, "input_width": 100000}, "implausible input size 100000x100000"),
    ({"input_height": 7}, "implausible input size 64x7"),
    ({"input_width": 0}, "implausible input size 0x36"),
    ({"input_width": "64"}, "input_width must be an integer"),
    ({"input_width": 64.5}, "input_width must be an integer"),
    ({"camera_in_base": [0.0] * 15}, "camera_in_base .* needs 16 values"),
    ({"camera_in_base": [math.nan] * 16}, "camera_in_base .* must be finite"),
    ({"arm_viewing_pose": [0.1, math.inf, 0, 0, 0]}, "arm_viewing_pose must be finite"),
    ({"label_units": {"x": "m", "y": "m", "yaw": "rad"}}, "label units"),
    ({"camera": {"width": -672, "height": 376}}, "camera width must be a positive integer"),
    ({"camera": []}, "camera must be a mapping"),
    ({"arch_params": [1, 2]}, "arch_params must be a mapping"),
    ({"architecture": ""}, "architecture must be a name"),
]


@pytest.mark.parametrize("change,msg", BAD, ids=[json.dumps(c)[:40] for c, _ in BAD])
def test_each_bad_field_is_refused_with_the_file_named(change: dict, msg: str) -> None:
    with pytest.raises(ModelError, match=f"^m.onnx: .*{msg}"):
        ModelMeta.from_dict({**GOOD, **change}, "m.onnx")


def test_missing_fields_and_non_mappings() -> None:
    with pytest.raises(ModelError, match="missing 'input_width'"):
        ModelMeta.from_dict({k: v for k, v in GOOD.items() if k != "input_width"})
    with pytest.raises(ModelError, match="not a mapping"):
        ModelMeta.from_dict([GOOD])
    with pytest.raises(ModelError, match="not valid JSON"):
        ModelMeta.from_json("{")
    with pytest.raises(ModelError, match="must be finite"):  # JSON's NaN is read as nan
        ModelMeta.from_json(json.dumps({**GOOD, "mean": [float("nan"), 0, 0]}))


def test_direct_construction_is_checked_too() -> None:
    with pytest.raises(ModelError, match="unknown yaw encoding"):
        ModelMeta(architecture="thesis", input_width=64, input_height=36, yaw_encoding="x")
    with pytest.raises(ModelError, match="implausible input size"):
        ModelMeta(architecture="thesis", input_width=4, input_height=36)


def test_metadata_and_onnx_models_need_no_torch(tmp_path: Path) -> None:
    """The runtime reads metadata, and runs an ONNX file, with torch unimportable."""
    pytest.importorskip("onnxruntime")
    from tests.infer.conftest import make_model_file
    from youbotloc.model.export import export_onnx
    onnx_path = export_onnx(make_model_file(tmp_path / "m.pt"), tmp_path / "m.onnx").path
    code = (
        "import sys; sys.modules['torch'] = None\n"  # any 'import torch' now fails
        "import numpy as np\n"
        "from youbotloc.model.io import read_meta\n"
        "from youbotloc.infer.backends import open_model\n"
        f"meta = read_meta({str(onnx_path)!r})\n"
        f"m = open_model({str(onnx_path)!r}, device='cpu')\n"
        "pose = m.predict(np.zeros((36, 64, 3), np.uint8))\n"
        "print(meta.input_width, m.backend.name, len(pose))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["64", "onnxruntime", "3"]
