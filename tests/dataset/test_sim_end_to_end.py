"""The time-correction sign end to end in the simulated world (``youbotloc.sim``): the sim base
stamps odometry on the simulated youBot PC's clock (ahead by ``sim.remote_clock_offset_s``);
labels built with the clock correction are closer to the simulator's ground truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("youbotloc.sim.camera")
pytest.importorskip("youbotloc.sim.world")


def test_corrected_odometry_labels_are_closer_to_ground_truth(tmp_path: Path) -> None:
    from youbotloc.config import default_config
    from youbotloc.dataset.build import build_dataset
    from youbotloc.dataset.format import Dataset
    from youbotloc.record.recorder import record_session
    from youbotloc.registry import DeviceContext

    cfg = default_config()
    cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(
        cfg.recorder, min_free_disk_mb=0.0, stop_free_disk_mb=0.0))
    ctx = DeviceContext.for_config(cfg)
    assert ctx.clock.is_virtual
    sess = record_session(cfg, ctx, tmp_path / "sim", 8.0)
    build_dataset([sess], tmp_path / "gt", label_source="ground_truth", to_camera=False,
                  plot=False)
    c = build_dataset([sess], tmp_path / "c", label_source="odometry", to_camera=False,
                      plot=False)
    build_dataset([sess], tmp_path / "r", label_source="odometry", time_correction=False,
                  to_camera=False, plot=False)
    off = cfg.sim.remote_clock_offset_s * 1e3
    assert c.time_correction[0]["offset_ms_start"] == pytest.approx(off, abs=2.0)
    g = Dataset.open(tmp_path / "gt").labels

    def err(path: Path) -> float:
        lab = Dataset.open(path).labels
        common = np.intersect1d(g["t_ns"], lab["t_ns"])
        gi, li = np.searchsorted(g["t_ns"], common), np.searchsorted(lab["t_ns"], common)
        return float(np.mean(np.hypot(g["x_m"][gi] - lab["x_m"][li],
                                      g["y_m"][gi] - lab["y_m"][li])))
    e_c, e_r = err(tmp_path / "c"), err(tmp_path / "r")
    assert e_c < e_r
    # the uncorrected error is about speed * offset larger
    assert e_r - e_c > 0.3 * cfg.sim.speed_m_s * cfg.sim.remote_clock_offset_s


def test_sim_session_build_writes_the_camera_pose(tmp_path: Path) -> None:
    """geometry.csv of a simulator session: T_map_cam = planar(base) @ T_base_cam, so its
    planar projection is the camera label and its height is the mount's."""
    import math

    from youbotloc.config import default_config
    from youbotloc.dataset.build import build_dataset
    from youbotloc.dataset.format import Dataset
    from youbotloc.geometry import camera_planar
    from youbotloc.record.recorder import record_session
    from youbotloc.registry import DeviceContext

    cfg = default_config()
    cfg = dataclasses.replace(cfg, recorder=dataclasses.replace(
        cfg.recorder, min_free_disk_mb=0.0, stop_free_disk_mb=0.0))
    sess = record_session(cfg, DeviceContext.for_config(cfg), tmp_path / "sim", 2.0)
    s = build_dataset([sess], tmp_path / "d", label_source="ground_truth", plot=False)
    d = Dataset.open(tmp_path / "d")
    assert s.kept == len(d) > 30 and d.manifest["camera"]["frame_source"] == "sim"
    t_bc = np.asarray(d.manifest["camera_in_base"])
    for i in range(0, len(d), 9):
        t = d.geometry(i).t_map_cam
        assert t is not None
        np.testing.assert_allclose(t[:3, :3].T @ t[:3, :3], np.eye(3), atol=1e-9)
        assert t[2, 3] == pytest.approx(t_bc[2, 3], abs=1e-9)
        p = camera_planar(t)
        assert (p.x, p.y) == pytest.approx((d.labels["x_m"][i], d.labels["y_m"][i]), abs=1e-5)
        assert math.remainder(math.degrees(p.yaw) - d.labels["yaw_deg"][i], 360) == \
            pytest.approx(0.0, abs=1e-3)
