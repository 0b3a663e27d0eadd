"""Training's refusals: a mismatched input size, a batch of one under batch normalisation, an
unwritable output, absurd sizes, NaN losses and truncated frames: each is refused before the
first epoch or fixed, with a one-line error."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from tests.conftest import tiny_config
from tests.fakes.pose_images import write_dataset
from youbotloc.config.train import TrainConfig
from youbotloc.dataset.format import Dataset
from youbotloc.errors import DatasetError, ModelError, UsageError
from youbotloc.files import atomic_path
from youbotloc.model.batches import check_batches, epoch_batches
from youbotloc.model.io import ModelMeta
from youbotloc.model.train import fit_input_size, train

if TYPE_CHECKING:
    from torch import nn

torch = pytest.importorskip("torch")

#: 60 frames, frame-count blocks: 3 x (11 train, 4 select, 5 test) = 33 / 12 / 15 rows.
#: 33 = 4 x 8 + 1: with batch 8 the old loop's last batch had one frame (BatchNorm1d crash).
PATTERN = "train:11,select:4,test:5"


@pytest.fixture(scope="module")
def odd_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("odd") / "ds", n=60, width=32, height=24,
                         pattern=PATTERN, kind="smooth")


def small(**kw: object) -> TrainConfig:
    base: dict[str, object] = dict(input_width=32, input_height=24, batch_size=8, epochs=1,
                                   patience=1, cache=False)
    base.update(kw)
    return tiny_config(**base)


def test_epoch_batches_never_leave_one_frame_alone() -> None:
    assert epoch_batches(list(range(17)), 8) == [list(range(8)), list(range(8, 17))]
    assert epoch_batches(list(range(16)), 8) == [list(range(8)), list(range(8, 16))]
    assert epoch_batches(list(range(9)), 8) == [list(range(9))]
    assert epoch_batches(list(range(10)), 8) == [list(range(8)), [8, 9]]
    with pytest.raises(UsageError, match="batch_size 1"):
        check_batches(100, 1, 1, batch_norm=True)
    with pytest.raises(UsageError, match="at least 2"):
        check_batches(1, 8, 1, batch_norm=True)
    check_batches(1, 1, 1, batch_norm=False)  # no batch norm: a batch of one trains fine


def test_a_last_batch_of_one_trains_through_the_epoch(odd_dataset: Path, tmp_path: Path) -> None:
    sp = Dataset.open(odd_dataset).split("time_block")
    assert len(sp.train) % 8 == 1  # the trap's precondition
    res = train(odd_dataset, tmp_path / "m.pt", small(architecture="cnn_bn"), progress=False)
    assert res.epochs_run == 1


def test_input_aspect_follows_the_dataset_or_is_refused() -> None:
    cfg = TrainConfig()  # 336x188, 16:9
    picked = fit_input_size(cfg, (640, 480), auto=True)
    assert (picked.input_width, picked.input_height) == (336, 252)  # 336 * 3 / 4
    with pytest.raises(UsageError, match=r"640x480 \(4:3\).*--input-size 336x252"):
        fit_input_size(cfg, (640, 480), auto=False)
    assert fit_input_size(cfg, (672, 376), auto=False) is cfg  # ZED VGA: same aspect


def test_model_selection_never_reads_test_rows(odd_dataset: Path, tmp_path: Path) -> None:
    """Hybrid k/mode/blend, early stopping and the best checkpoint come from select rows only:
    changing every test label changes nothing in the saved model."""
    from youbotloc.model.io import load_model
    other = tmp_path / "other"
    shutil.copytree(odd_dataset, other)
    sp = Dataset.open(odd_dataset).split("time_block")
    with open(other / "labels.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in sp.test:
        rows[r]["x_m"] = f"{float(rows[r]['x_m']) + 7.0:.6f}"
        rows[r]["yaw_deg"] = "-179.0"
    with open(other / "labels.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cfg = small(architecture="hybrid", epochs=2, patience=2)
    ra = train(odd_dataset, tmp_path / "a.pt", cfg, progress=False)
    rb = train(other, tmp_path / "b.pt", cfg, progress=False)
    a, b = load_model(tmp_path / "a.pt"), load_model(tmp_path / "b.pt")
    sa, sb = a.module.state_dict(), b.module.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=0, atol=0)
    for key in ("mode", "k", "blend"):
        assert a.meta.arch_params[key] == b.meta.arch_params[key]
    assert ra.best_epoch == rb.best_epoch and ra.val_pos_err_m == rb.val_pos_err_m
    # the model file says how it was split and tuned
    split = a.meta.train["split"]
    assert split["kind"] == "time_block" and split["params"]["pattern"] == PATTERN
    assert split["rows"] == {"train": len(sp.train), "select": len(sp.select),
                             "test": len(sp.test)}
    assert a.meta.train["tuned_on"] == "select"


def test_the_reported_error_is_what_the_saved_hybrid_answers(odd_dataset: Path,
                                                             tmp_path: Path) -> None:
    from youbotloc.model.data import load_frames
    from youbotloc.model.io import load_model
    from youbotloc.model.preprocess import normalise_rgb
    res = train(odd_dataset, tmp_path / "h.pt", small(architecture="hybrid", epochs=2),
                progress=False)
    m = load_model(tmp_path / "h.pt")
    ds = Dataset.open(odd_dataset)
    sel = ds.split("time_block").select
    x = torch.from_numpy(normalise_rgb(np.asarray(load_frames(ds, 32, 24, cache=False))[sel],
                                       m.meta.mean, m.meta.std))
    with torch.no_grad():
        out = m.module(x).numpy().astype(np.float64)
    # independent decode: cm -> m, (cos, sin) -> angle
    px, py = out[:, 0] / 100, out[:, 1] / 100
    err = np.hypot(px - ds.labels["x_m"][sel], py - ds.labels["y_m"][sel])
    assert res.val_pos_err_m == pytest.approx(float(err.mean()), rel=1e-4)
    assert m.meta.train["val_pos_err_m"] == pytest.approx(float(err.mean()), rel=1e-4)
    assert "regression_pos_err_m" in m.meta.train


def test_unwritable_output_is_refused_before_training(odd_dataset: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(UsageError, match="cannot write the model there"):
        train(odd_dataset, blocker / "m.pt", small(), progress=False)
    assert not list(tmp_path.rglob("*.tmp*"))


def test_a_failed_save_keeps_the_checkpoint_elsewhere(odd_dataset: Path, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import youbotloc.model.train as tr
    real = tr.save_model

    def failing(path: str | Path, module: nn.Module, meta: ModelMeta) -> Path:
        if Path(path).parent == tmp_path:
            with atomic_path(path) as tmp:  # the disk fills half way through the write
                tmp.write_bytes(b"")
                raise OSError(28, "No space left on device")
        return real(path, module, meta)
    monkeypatch.setattr(tr, "save_model", failing)
    with pytest.raises(ModelError, match="the checkpoint was kept at .*rescued"):
        train(odd_dataset, tmp_path / "m.pt", small(), progress=False)
    assert not list(tmp_path.glob("*.tmp*"))
    from youbotloc.files import cache_dir
    assert (cache_dir() / "rescued" / "m.pt").is_file()


@pytest.mark.parametrize("arch,size,params,match", [
    ("thesis", (32, 18), {}, "too small for the thesis"),
    ("thesis", (64, 48), {"filters": 1e9}, r"filters: must be <= 4096, got 1000000000$"),
    ("cnn_bn", (64, 48), {"hidden": -3}, "hidden"),
    ("cnn_bn", (64, 48), {"channels": [32, 2.5]}, "channels"),
    ("hybrid", (64, 48), {"k": 0}, "k: must be >= 1"),
    ("thesis", (512, 512), {"filters": 1, "dense": [65536, 64]}, "too big"),
])
def test_absurd_sizes_are_refused_before_allocation(odd_dataset: Path, tmp_path: Path, arch: str,
                                                    size: tuple[int, int], params: dict,
                                                    match: str) -> None:
    from youbotloc.model.nets import build
    with pytest.raises(ModelError, match=match):
        build(arch, params, size)
    if size == (32, 18):  # and through train, on 16:9 images of that size
        wide = write_dataset(tmp_path / "wide", n=20, width=32, height=18, pattern=PATTERN,
                             kind="smooth")
        cfg = small(architecture=arch, input_width=32, input_height=18)
        with pytest.raises(ModelError, match=match):
            train(wide, tmp_path / "m.pt", cfg, progress=False, auto_input_size=False)
        assert not (tmp_path / "m.pt").exists()


def test_nan_loss_says_what_to_do(odd_dataset: Path, tmp_path: Path,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import youbotloc.model.train as tr
    monkeypatch.setattr(tr, "pose_loss", lambda p, t, w: (p - t).abs().sum() * float("nan"))
    with pytest.raises(ModelError, match="learning_rate"):
        train(odd_dataset, tmp_path / "m.pt", small(), progress=False)


def test_a_truncated_jpeg_is_refused(tmp_path: Path) -> None:
    import cv2

    from youbotloc.images import parse_header
    from youbotloc.model.data import load_frames
    root = write_dataset(tmp_path / "ds", n=10, width=32, height=24, pattern=PATTERN,
                         kind="smooth")
    img = cv2.imread(str(root / "images" / "000003.png"))
    assert img is not None
    ok, buf = cv2.imencode(".jpg", img)
    data = buf.tobytes()
    assert parse_header(data, data, len(data)).size == (32, 24)
    half = data[: len(data) // 2]
    with pytest.raises(DatasetError, match="truncated JPEG"):
        parse_header(half, half, len(half))
    (root / "images" / "000003.png").write_bytes(data[: len(data) // 2])  # a cut-off JPEG
    with pytest.raises(DatasetError, match=r"000003.png: truncated JPEG .*row 3"):
        load_frames(Dataset.open(root), 32, 24, cache=False)


def test_frozen_backbone_trains_only_the_head(odd_dataset: Path, tmp_path: Path) -> None:
    pytest.importorskip("efficientnet_lite_pytorch")
    from youbotloc.model.io import load_model
    from youbotloc.model.nets import build
    torch.manual_seed(0)  # what train does before it builds: the same untrained head
    ref = build("efficientnet_lite0", {"outputs": 4}, (32, 24)).state_dict()
    cfg = small(architecture="efficientnet_lite0", freeze_backbone=True, epochs=2,
                learning_rate=1e-2)
    res = train(odd_dataset, tmp_path / "f.pt", cfg, progress=False)
    assert res.epochs_run >= 1
    got = load_model(tmp_path / "f.pt").module.state_dict()
    backbone = [k for k in got if k.startswith("backbone.")]
    assert backbone and all(torch.equal(got[k], ref[k]) for k in backbone)  # frozen: ImageNet
    assert not torch.equal(got["fc_out.weight"], ref["fc_out.weight"])  # the head learnt
    with pytest.raises(UsageError, match="pretrained backbone"):
        train(odd_dataset, tmp_path / "g.pt", small(architecture="cnn_bn", freeze_backbone=True),
              progress=False)
