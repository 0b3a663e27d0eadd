"""Import, train and evaluate end to end: a generated RGB-D sequence in the TUM RGB-D layout (a
source world whose up is -y), ``dataset import``, ``train``, ``evaluate``; the errors are
checked against a thumbnail lookup computed here, from the source files, without youbotloc's
lookup code."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("torch")

from tests.fakes.pose_images import (
    R_SRC_ROOM_UP_MINUS_Y,
    Room,
    write_tum_rgbd,
)
from youbotloc.cli import main

PATTERN = "train:40,skip:2,select:8,skip:2,test:12,skip:2"  # frames: 66 per period


def _thumb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    v = cv2.resize(g, (32, 24), interpolation=cv2.INTER_AREA).astype(np.float64).ravel()
    v -= v.mean()
    return v / (np.linalg.norm(v) + 1e-12)


@pytest.mark.slow
def test_import_train_evaluate_a_tum_rgbd_sequence(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import torch
    torch.set_num_threads(2)
    monkeypatch.setenv("YOUBOTLOC_CACHE", str(tmp_path / "cache"))
    # laps of a loop in a 4 m room (7.37 s each, drifting sideways): the test blocks revisit
    # places the fit blocks saw, never the same frames
    t = np.arange(264) / 10.0
    ph = 2 * np.pi * t / 7.37
    radius = 1.2 + 0.1 * np.sin(0.3 * t)
    yaw = np.angle(np.exp(1j * (ph + np.pi / 2 + 0.15 * np.sin(3 * ph))))
    traj = np.stack([t, 2.0 + radius * np.cos(ph), 1.5 + 0.75 * radius * np.sin(ph), yaw],
                    axis=1)
    seq = write_tum_rgbd(tmp_path / "seq", traj, room=Room(length=4.0, seed=5), width=64,
                         height=48, r_src_room=R_SRC_ROOM_UP_MINUS_Y)
    ds = tmp_path / "ds"
    assert main(["dataset", "import", "--tum-rgbd", str(seq), "--out", str(ds), "--up=-y",
                 "--intrinsics", "32 32 31.5 23.5", "--split-pattern", PATTERN,
                 "--no-plot"]) == 0
    assert "264 of 264 frames imported" in capsys.readouterr().out

    cfg = tmp_path / "robot.yaml"
    cfg.write_text("train:\n  architecture: cnn_bn\n  input_width: 48\n  input_height: 36\n"
                   "  batch_size: 16\n  epochs: 4\n  patience: 4\n  learning_rate: 0.003\n"
                   "  workers: 0\n")
    model = tmp_path / "m.pt"
    assert main(["-c", str(cfg), "train", str(ds), "--out", str(model)]) == 0
    capsys.readouterr()
    ev = tmp_path / "ev"
    assert main(["evaluate", str(model), str(ds), "--json", "--no-plots",
                 "--out", str(ev)]) == 0
    rep = json.loads(capsys.readouterr().out)

    # the split as stored, read directly; truth = the poses the frames were rendered at
    split = json.loads((ds / "splits" / "time_block.json").read_text())
    fit = sorted(split["train"] + split["select"])
    test = split["test"]
    assert rep["split"] == "time_block" and rep["model"]["frames"] == len(test) > 30
    with open(ds / "labels.csv", newline="") as f:
        names = [r["image"].split("/")[-1] for r in csv.DictReader(f)]
    rgb = {Path(line.split()[1]).name: k for k, line in enumerate(
        (seq / "rgb.txt").read_text().splitlines()[1:])}
    src_idx = np.array([rgb[n] for n in names])          # dataset row -> trajectory row
    truth = traj[src_idx]

    # the lookup: nearest fit frame by thumbnail correlation, its rendered pose as the answer
    thumbs = np.stack([_thumb(seq / "rgb" / n) for n in names])
    sim = thumbs[test] @ thumbs[fit].T
    nn = np.asarray(fit)[np.argmax(sim, axis=1)]
    lookup_err = np.hypot(truth[nn, 1] - truth[test, 1], truth[nn, 2] - truth[test, 2])
    mean_err = np.hypot(truth[fit, 1].mean() - truth[test, 1],
                        truth[fit, 2].mean() - truth[test, 2]).mean()

    # evaluate's per-frame truth is the rendered pose (the import's projection, end to end)
    with open(ev / "predictions.csv", newline="") as f:
        pred = list(csv.DictReader(f))
    assert [int(r["row"]) for r in pred] == test
    for r in pred[::7]:
        t = truth[int(r["row"])]
        assert (float(r["x_m"]), float(r["y_m"])) == pytest.approx((t[1], t[2]), abs=1e-3)
        dyaw = (float(r["yaw_deg"]) - math.degrees(t[3]) + 180) % 360 - 180
        assert abs(dyaw) < 0.01
    pe = np.array([float(r["pos_err_m"]) for r in pred])
    assert np.mean(pe) == pytest.approx(rep["model"]["position_m"]["mean"], rel=1e-3, abs=1e-3)

    # evaluate's own lookup baseline agrees with the one computed here (it thumbnails the
    # frames after resizing them to the model input, so not to the last digit)
    ours = float(lookup_err.mean())
    theirs = rep["baselines"]["lookup_thumbnails_32x24"]["position_m"]["mean"]
    assert theirs == pytest.approx(ours, rel=0.2, abs=0.03)
    # the lookup finds the place (the room is textured), far better than guessing the mean
    assert ours < 0.5 * mean_err
    # and the trained network learnt more than the mean pose
    model_err = rep["model"]["position_m"]["mean"]
    assert model_err < 0.8 * mean_err, (model_err, ours, mean_err)
    if os.environ.get("YOUBOTLOC_E2E_PRINT"):
        print(f"model {model_err:.3f} m, lookup {ours:.3f} m (evaluate {theirs:.3f}), "
              f"mean pose {mean_err:.3f} m")
