"""Regenerate ``sim_tiny.pt``: a tiny thesis network (84x47 input, cos/sin yaw) trained on 600
frames of the simulated ZED (scale 0.125, the first 60 s of the default shuttle route), used by
``tests/infer/test_e2e_trained.py``. About a minute on a laptop:

    python tests/infer/data/make_sim_tiny.py

Re-run it when the simulated scene or renderer changes (the test then reports a large error).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

OUT = Path(__file__).with_name("sim_tiny.pt")
CAMERA_YAML = "camera: {plugin: sim, params: {fps: 30, scale: 0.125}}\n"


def main() -> None:
    import torch

    from youbotloc.config import loads_config, parse_mapping
    from youbotloc.model.io import ModelMeta, save_model
    from youbotloc.model.nets import build
    from youbotloc.model.preprocess import encode_labels, preprocess_batch
    from youbotloc.registry import DeviceContext
    from youbotloc.sim.camera import SimCamera
    from youbotloc.sim.world import get_world

    t_start = time.time()
    cfg = loads_config(CAMERA_YAML)
    ctx = DeviceContext.for_config(cfg)
    cam = SimCamera(parse_mapping(SimCamera.Config, cfg.camera.params), ctx)
    world = get_world(ctx)
    t0 = ctx.clock.now_ns()
    ts = [t0 + int(i * 0.1e9) for i in range(600)]
    imgs = [cam.render_at(t, key=i)[0].copy() for i, t in enumerate(ts)]
    poses = [world.base_pose(t) for t in ts]
    h, w = imgs[0].shape[:2]
    params = {"filters": 8, "dense": [32, 16]}
    meta = ModelMeta(architecture="thesis", input_width=w, input_height=h, arch_params=params,
                     yaw_encoding="cos_sin",
                     camera={"mode": "sim", "eye": "left", "width": w, "height": h},
                     arm_viewing_pose=tuple(cfg.arm_poses["viewing"]), label_frame="base")
    x = torch.from_numpy(preprocess_batch(imgs, meta))
    y = torch.from_numpy(encode_labels(np.array([p.x for p in poses]),
                                       np.array([p.y for p in poses]),
                                       np.degrees([p.yaw for p in poses]), "cos_sin"))
    torch.manual_seed(0)
    net = build("thesis", dict(params, outputs=4), (w, h), pretrained=False)
    net.set_label_stats(y.mean(0), y.std(0))
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(400):
        idx = torch.randint(0, len(x), (32,), generator=g)
        loss = ((net(x[idx]) - y[idx]).abs() / y.std(0)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        p = net(x).numpy()
    err = np.hypot(p[:, 0] - y[:, 0].numpy(), p[:, 1] - y[:, 1].numpy()) / 100
    save_model(OUT, net, meta)
    print(f"{OUT}: training error {err.mean():.3f} m, {time.time() - t_start:.0f} s")


if __name__ == "__main__":
    main()
