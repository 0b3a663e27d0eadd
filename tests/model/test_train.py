from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from youbotloc.dataset.format import Dataset
from youbotloc.errors import ModelError, UsageError
from youbotloc.model.checkpoints import side_paths
from youbotloc.model.io import load_model, read_meta
from youbotloc.model.loss import loss_weights, pose_loss
from youbotloc.model.train import train


def test_loss_is_mean_absolute_error_in_cm_and_degrees() -> None:
    pred = torch.tensor([[100.0, -30.0, 10.0]])  # 1 m, -0.3 m, 10 deg off
    zero = torch.zeros(1, 3)
    assert pose_loss(pred, zero, torch.from_numpy(loss_weights(3))).item() == \
        pytest.approx((100 + 30 + 10) / 3)
    # cos/sin: a 90 deg error at yaw 0 -> |dcos| = 1, |dsin| = 1 -> 57.3 "degrees"
    p4 = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    t4 = torch.tensor([[0.0, 0.0, 1.0, 0.0]])
    assert pose_loss(p4, t4, torch.from_numpy(loss_weights(4))).item() == \
        pytest.approx(57.2958 / 3, rel=1e-4)


def test_training_learns_far_better_than_the_mean_pose(tiny_dataset: Path,
                                                       tmp_path: Path) -> None:
    ds = Dataset.open(tiny_dataset)
    tr, va = ds.split("time_block")[:2]  # training reports on the select rows
    lab = ds.labels
    mean_err = np.hypot(lab["x_m"][va] - lab["x_m"][tr].mean(),
                        lab["y_m"][va] - lab["y_m"][tr].mean()).mean()
    res = train(tiny_dataset, tmp_path / "m.pt",
                tiny_config(architecture="thesis", epochs=4, patience=4, learning_rate=1e-3),
                progress=False)
    assert res.val_pos_err_m < 0.3 * mean_err, (res.val_pos_err_m, mean_err)
    meta = read_meta(res.model_path)
    assert meta.dataset_hash == ds.manifest_hash
    assert meta.train["best_epoch"] == res.best_epoch
    assert meta.camera["mode"] == "sim" and meta.arm_viewing_pose is not None
    paths = side_paths(res.model_path)
    rows = list(csv.DictReader(open(paths["log"], encoding="utf-8")))
    assert len(rows) == res.epochs_run and float(rows[0]["val_loss"]) > 0
    assert paths["curves"].stat().st_size > 1000


def test_early_stopping_and_best_checkpoint(tiny_dataset: Path, tmp_path: Path) -> None:
    # a learning rate so small that the validation loss cannot improve after epoch 1
    res = train(tiny_dataset, tmp_path / "m.pt",
                tiny_config(architecture="thesis", epochs=20, patience=2, learning_rate=1e-12),
                progress=False)
    assert res.stopped_early and res.epochs_run == 3 and res.best_epoch == 1


def test_resume_repeats_an_uninterrupted_run(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = tiny_config(epochs=3, augment=True)
    full = train(tiny_dataset, tmp_path / "full.pt", cfg, progress=False)
    train(tiny_dataset, tmp_path / "part.pt", tiny_config(epochs=2, augment=True),
          progress=False)
    resumed = train(tiny_dataset, tmp_path / "part.pt", cfg, resume=True, progress=False)
    assert resumed.epochs_run == 1
    a = torch.load(side_paths(tmp_path / "full.pt")["last"], weights_only=True)
    b = torch.load(side_paths(tmp_path / "part.pt")["last"], weights_only=True)
    assert a["epoch"] == b["epoch"] == 3
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-5)
    assert [h["val_loss"] for h in full.history] == pytest.approx(
        [h["val_loss"] for h in resumed.history], rel=1e-5)


def test_refusals(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.pt"
    out.write_bytes(b"precious")
    with pytest.raises(UsageError, match="exists"):
        train(tiny_dataset, out, tiny_config(), progress=False)
    assert out.read_bytes() == b"precious"
    with pytest.raises(UsageError, match="resume"):
        train(tiny_dataset, tmp_path / "other.pt", tiny_config(), resume=True, progress=False)
    with pytest.raises(ModelError, match="architecture"):
        train(tiny_dataset, tmp_path / "x.pt", tiny_config(architecture="nope"),
              progress=False)


def test_hybrid_stores_its_retrieval_bank(tiny_dataset: Path, tmp_path: Path) -> None:
    res = train(tiny_dataset, tmp_path / "h.pt",
                tiny_config(architecture="hybrid", epochs=1, yaw_encoding="cos_sin"),
                progress=False)
    loaded = load_model(res.model_path)
    n_train = len(Dataset.open(tiny_dataset).split("time_block")[0])
    assert loaded.meta.arch_params["bank_size"] == n_train == loaded.module.bank_size


def test_device_choice() -> None:
    from youbotloc.model.train import pick_device
    assert pick_device("cpu").type == "cpu"
    assert pick_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match="CUDA"):
            pick_device("cuda")
