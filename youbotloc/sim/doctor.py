"""``youbotloc doctor`` checks for the simulated youBot: :func:`sim_checks` is the ``sim``
plugins' :meth:`~youbotloc.interfaces.Device.doctor_checks` hook."""

from __future__ import annotations

import time

from youbotloc import registry
from youbotloc.clock import Clock, MonotonicClock, VirtualClock
from youbotloc.config import Config, PluginSpec
from youbotloc.doctor import Check, Status

#: below this rendering rate at the model's input size, recording in virtual time is slow
MIN_FPS = 150.0


SECTIONS = ("base", "arm", "camera")


def sim_checks(kind: str, spec: PluginSpec, cfg: Config) -> list[Check]:
    """The ``sim`` plugins' doctor hook: the simulated world builds (reported once, by the
    first simulated section), and for the camera, it renders sane frames and how fast."""
    sims = [k for k in SECTIONS if getattr(cfg, k).plugin == spec.plugin]
    first = bool(sims) and kind == sims[0]
    if not first and kind != "camera":
        return []
    import numpy as np

    from youbotloc.sim.world import SIM_EPOCH_NS, get_world

    out: list[Check] = []
    virtual = len(sims) == 3 and not cfg.sim.realtime  # as DeviceContext.for_config decides
    clock: Clock = VirtualClock(SIM_EPOCH_NS) if virtual else MonotonicClock()
    try:
        ctx = registry.DeviceContext(cfg, clock)
        world = get_world(ctx)
    except Exception as err:  # doctor reports, never crashes
        return [Check("sim world", "fail", str(err), "fix the sim: section of the config")
                ] if first else []
    if first:
        mode = "virtual time" if virtual else "real time"
        route: str = cfg.sim.route
        if world.route is not None:
            route += (f" ({world.route.length_m():.0f} m in {world.route.duration / 60:.0f} "
                      "min before it repeats)")
        out.append(Check("sim world", "ok",
                         f"{', '.join(sims)} simulated in {mode}; seed {cfg.sim.seed}, route "
                         f"{route}, {len(world.scene.quads)} textured faces, youBot PC clock "
                         f"{cfg.sim.remote_clock_offset_s:+.3f} s"))
    if kind != "camera":
        return out
    try:
        params = dict(spec.params)
        params["scale"] = min(1.0, 672.0 / float(params.get("resolution", (1344, 376))[0]))
        params["stereo"] = False
        cam = registry.create("camera", PluginSpec(spec.plugin, params), ctx, ("camera",))
        times = [world.t0_ns + int(k * 3e9) for k in range(30)]
        cam.render_at(times[0], 0)
        t0 = time.perf_counter()
        imgs = [cam.render_at(t, k)[0] for k, t in enumerate(times)]
        fps = len(times) / (time.perf_counter() - t0)
    except Exception as err:
        return out + [Check("sim camera", "fail", str(err), "check camera.params")]
    grey = np.stack(imgs).mean(axis=3)
    if grey.std() < 10 or not 30 < grey.mean() < 225:
        out.append(Check("sim camera", "fail",
                         f"frames look blank (mean {grey.mean():.0f}, std {grey.std():.1f})",
                         "check camera_mount and the arm's start_pose: is the camera inside "
                         "the room and looking into it?"))
    else:
        out.append(Check("sim camera", "ok", f"frames look like the lab (mean grey "
                                             f"{grey.mean():.0f}, contrast {grey.std():.0f})"))
    status: Status = "ok" if fps >= MIN_FPS else "warn"
    out.append(Check("sim rendering rate", status,
                     f"{fps:.0f} frames/s at 336x188 on this machine",
                     "" if status == "ok" else "a busy or slow machine: recording in virtual "
                     "time will take longer; lower camera fps or scale"))
    return out
