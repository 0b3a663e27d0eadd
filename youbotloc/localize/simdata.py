"""A stereo dataset from the simulator, written directly (no recorder, no dataset build).

:func:`make_sim_dataset` drives the simulated world along its route, renders both eyes of the
simulated ZED (exposure and sensor noise as the camera plugin adds them) and writes a dataset
v2 with :class:`~youbotloc.dataset.format.DatasetWriter`: the left eye in ``images/``, the right
eye in ``right/``, the exact ``T_map_cam`` of every frame in ``geometry.csv``, the renderer's
intrinsics and the stereo baseline in the manifest, base-frame labels with ``camera_in_base``,
and the project's time-block split (:data:`~youbotloc.dataset.format.DEFAULT_BLOCK_PATTERN`).

The bench (``bench/localize.py``), the tests and the demo use it until the recorder keeps the
right eye and dataset build writes the geometry; then ``record`` + ``dataset build`` make the
same thing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from youbotloc import registry
from youbotloc.clock import SIM_EPOCH_NS, VirtualClock, s_to_ns
from youbotloc.config import PluginSpec, default_config
from youbotloc.dataset.format import (
    DEFAULT_BLOCK_PATTERN,
    DatasetWriter,
    FrameGeometry,
    LabelRow,
    parse_block_pattern,
    time_block_split,
)
from youbotloc.errors import DatasetError
from youbotloc.geometry import wrap_angle
from youbotloc.registry import DeviceContext
from youbotloc.youbot.kinematics import camera_in_base, camera_pose_2d


@dataclass(frozen=True)
class SimDataSpec:
    """What to render. ``period_s`` is the capture interval; ``scale`` 1.0 is 672 x 376."""

    frames: int = 1500
    period_s: float = 0.2
    start_s: float = 0.0
    scale: float = 1.0
    seed: int = 0
    route: str = "shuttle"
    stereo: bool = True
    jpeg_quality: int = 95
    split_pattern: str = DEFAULT_BLOCK_PATTERN


def make_sim_dataset(out: str | Path, spec: SimDataSpec | None = None, *,
                     overwrite: bool = False) -> Path:
    """Render ``spec.frames`` stereo frames along the sim route into a dataset at ``out``."""
    spec = spec or SimDataSpec()
    if spec.frames < 1 or not spec.period_s > 0:
        raise DatasetError(f"sim dataset: need frames >= 1 and period_s > 0, got {spec}")
    cfg = default_config()
    cfg = _with_sim(cfg, seed=spec.seed, route=spec.route)
    ctx = DeviceContext(cfg, VirtualClock(SIM_EPOCH_NS))
    cam = registry.create("camera", PluginSpec("sim", {"stereo": spec.stereo,
                                                      "scale": spec.scale}), ctx)
    world = cam.world  # type: ignore[attr-defined]
    k = cam.intrinsics  # type: ignore[attr-defined]
    baseline = float(cam.config.baseline_m)  # type: ignore[attr-defined]
    t0 = world.t0_ns
    times = [t0 + s_to_ns(spec.start_s + i * spec.period_s) for i in range(spec.frames)]
    t_base_cam = camera_in_base(world.arm_q(times[0]), world.t_link5_cam)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(spec.jpeg_quality)]
    out = Path(out)
    with DatasetWriter(out, overwrite=overwrite) as w:
        tmp = out / ".render"
        tmp.mkdir(exist_ok=True)
        for i, t in enumerate(times):
            left, right, _gain = cam.render_at(t, key=i)  # type: ignore[attr-defined]
            name = f"{i:06d}.jpg"
            _imwrite(tmp / name, left, params)
            rel_right = ""
            if right is not None:
                _imwrite(tmp / ("r" + name), right, params)
                rel_right = w.add_image(tmp / ("r" + name), name, folder="right")
            rel = w.add_image(tmp / name, name)
            (tmp / name).unlink()
            (tmp / ("r" + name)).unlink(missing_ok=True)
            base = world.base_pose(t)
            t_map_cam = world.camera_pose(t)
            w.add(LabelRow(rel, int(t), base.x, base.y, float(np.degrees(wrap_angle(base.yaw))),
                           "sim", i), FrameGeometry(right=rel_right, t_map_cam=t_map_cam))
        tmp.rmdir()
        pat = parse_block_pattern(spec.split_pattern)
        w.write_split("time_block", time_block_split(times, pat), pat.to_dict())
        cam_off = camera_pose_2d(t_base_cam)
        manifest = {
            "image": {"width": k.width, "height": k.height, "resized": False},
            "camera": {"mode": "sim", "eye": "left", "width": k.width, "height": k.height,
                       "fps": 1.0 / spec.period_s, "calibration": None},
            "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
            "label_source": "sim_truth",
            "label_frame": "base",
            "camera_in_base": np.round(t_base_cam, 9).tolist(),
            "camera_offset_2d": [cam_off.x, cam_off.y, cam_off.yaw],
            "counts": {"frames": spec.frames, "kept": spec.frames, "rejected": {}},
            "sim": {"seed": spec.seed, "route": spec.route, "period_s": spec.period_s,
                    "start_s": spec.start_s, "scale": spec.scale},
        }
        if spec.stereo:
            manifest["stereo"] = {"dir": "right", "baseline_m": baseline}
        w.write_manifest(manifest)
    return out


def _imwrite(path: Path, img: np.ndarray, params: list[int]) -> None:
    ok, buf = cv2.imencode(path.suffix, img, params)
    if not ok:
        raise DatasetError(f"{path}: could not encode the image")
    path.write_bytes(buf.tobytes())


def _with_sim(cfg, *, seed: int, route: str):  # type: ignore[no-untyped-def]
    from dataclasses import replace
    return replace(cfg, sim=replace(cfg.sim, seed=int(seed), route=route))
