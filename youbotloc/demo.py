"""The whole pipeline on the simulated youBot: ``youbotloc demo`` and ``bench/accuracy.py``.

1. bring the simulated arm from ``rest`` to the ``viewing`` pose with the ``arm-pose`` logic,
2. record a session in virtual time (the simulated youBot PC's clock offset and drift corrected
   by timesync),
3. build a dataset labelled from the simulator's ground truth, moved to the camera pose,
4. train the pose CNN,
5. evaluate it on a time-block split (report and plots), beside the lookup baseline,
6. run the live runtime on a freshly driven stretch of the route, with fusion on and off,
   printing poses and their error against ground truth.

This module sits at the CLI level of the import order: it uses every part of the package and
nothing imports it except the CLI and the benchmarks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

import numpy as np

from youbotloc import registry
from youbotloc.cli.common import make_context
from youbotloc.config import Config, PluginSpec, default_config
from youbotloc.errors import UsageError
from youbotloc.types import PoseEstimate


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of each stage. ``quick()`` is a one-minute smoke run, ``full()`` the demo and
    ``accuracy()`` the benchmark's larger settings."""

    #: virtual seconds recorded and the camera rate while recording: few frames per second
    #: over a long drive covers every place many times without a big dataset.
    record_s: float
    fps: float
    input_width: int
    input_height: int
    epochs: int
    live_s: float
    architecture: str = "thesis"
    arch_params: dict[str, Any] = field(default_factory=dict)
    yaw_encoding: Literal["degrees", "cos_sin"] = "cos_sin"
    batch_size: int = 16
    patience: int = 3
    learning_rate: float = 1e-3
    augment: bool = False
    seed: int = 0
    #: the time-block split (see ``dataset build --split-pattern``)
    split_pattern: str = "train:24s,skip:2s,select:6s,skip:2s,test:14s,skip:2s"
    base_rate_hz: float = 100.0
    #: camera rate for the live stage (the ZED's VGA runs at up to 100 fps)
    live_fps: float = 15.0

    @classmethod
    def quick(cls) -> DemoSettings:
        return cls(record_s=600.0, fps=0.5, input_width=80, input_height=45, epochs=4,
                   live_s=4.0, base_rate_hz=20.0)

    @classmethod
    def full(cls) -> DemoSettings:
        return cls(record_s=1200.0, fps=1.25, input_width=80, input_height=45, epochs=10,
                   live_s=15.0)

    @classmethod
    def accuracy(cls) -> DemoSettings:
        return cls(record_s=3600.0, fps=1.25, input_width=336, input_height=188, epochs=30,
                   live_s=30.0, batch_size=8)


@dataclass
class StageTime:
    name: str
    seconds: float
    detail: str = ""


@dataclass
class LiveErrors:
    """Errors of the live poses against the simulator's truth (``base_link``'s planar pose)."""

    fusion: bool
    source: str
    count: int
    pos_mean_m: float
    pos_median_m: float
    yaw_mean_deg: float
    fps: float
    latency_mean_ms: float
    dropped_stale: int


@dataclass
class DemoReport:
    out: Path
    settings: DemoSettings
    stages: list[StageTime] = field(default_factory=list)
    artefacts: dict[str, str] = field(default_factory=dict)
    evaluation: dict[str, Any] = field(default_factory=dict)
    live: list[LiveErrors] = field(default_factory=list)
    timesync: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["out"] = str(self.out)
        return d


def demo_config(base: Config | None, settings: DemoSettings) -> Config:
    """The simulated set-up the demo runs: every device ``sim``, the camera at ``fps``."""
    cfg = base or default_config()
    for kind, spec in (("base", cfg.base), ("arm", cfg.arm), ("camera", cfg.camera)):
        if spec.plugin != "sim":
            raise UsageError(f"the demo runs on the simulated robot only, but {kind} is "
                             f"{spec.plugin!r} in {cfg.source.name}")
    cam_params = dict(cfg.camera.params)
    cam_params.setdefault("fps", settings.fps)
    train = dataclasses.replace(
        cfg.train, architecture=settings.architecture, arch_params=dict(settings.arch_params),
        input_width=settings.input_width, input_height=settings.input_height,
        yaw_encoding=settings.yaw_encoding, epochs=settings.epochs,
        batch_size=settings.batch_size, patience=settings.patience,
        learning_rate=settings.learning_rate, augment=settings.augment, split="time_block",
        seed=settings.seed, device="cpu")
    recorder = dataclasses.replace(cfg.recorder, base_rate_hz=settings.base_rate_hz)
    runtime = dataclasses.replace(cfg.runtime, backend="torch", device="cpu")
    return dataclasses.replace(
        cfg, camera=PluginSpec("sim", cam_params), sinks=[], train=train, runtime=runtime,
        recorder=recorder,
        sim=dataclasses.replace(cfg.sim, seed=settings.seed, realtime=False))


def run_demo(out: str | Path, settings: DemoSettings, *, config: Config | None = None,
             log: TextIO | None = None, overwrite: bool = False,
             progress: bool = False) -> DemoReport:
    """Run the six stages into ``out`` and return what they measured."""
    from youbotloc.arm_pose.motion import move_to
    from youbotloc.dataset.build import build_dataset
    from youbotloc.infer.runtime import run_live
    from youbotloc.model.evaluate import evaluate
    from youbotloc.model.metrics import position_error_m, yaw_error_deg
    from youbotloc.model.train import train
    from youbotloc.record.recorder import record_session
    from youbotloc.sim.world import get_world

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise UsageError(f"{out} already exists and is not empty (choose another --out or "
                         "pass --overwrite)")
    out.mkdir(parents=True, exist_ok=True)
    cfg = demo_config(config, settings)
    report = DemoReport(out=out, settings=settings)

    def say(msg: str) -> None:
        if log is not None:
            print(msg, file=log, flush=True)

    def stage(name: str, fn: Callable[[], str]) -> None:
        say(f"== {name}")
        t0 = time.monotonic()
        detail = fn()
        report.stages.append(StageTime(name, time.monotonic() - t0, detail))
        say(f"   {detail} ({time.monotonic() - t0:.1f} s)")

    ctx = make_context(cfg)
    world = get_world(ctx)

    # 1. the arm: start folded (rest), go to the viewing pose with the arm-pose logic.
    def arm_stage() -> str:
        with world.lock:
            world.arm.reset(cfg.arm_poses["rest"], ctx.clock.now_ns())
        arm = registry.create("arm", cfg.arm, ctx)
        arm.open()
        try:
            result = move_to(arm, cfg.arm_poses["viewing"], cfg.arm_safety, ctx.clock)
        finally:
            arm.close()
        return (f"arm at 'viewing' after {result.duration_s:.1f} s (virtual), residual "
                f"{math.degrees(result.max_residual_rad):.2f} deg")

    stage("arm-pose go viewing", arm_stage)

    session = out / "session"
    dataset = out / "dataset"
    model = out / "model.pt"
    evaldir = out / "evaluation"

    def record_stage() -> str:
        record_session(cfg, ctx, session, settings.record_s, drive="route")
        from youbotloc.record.session import Session
        sess = Session.open(session)
        fit = sess.clock_model()
        report.timesync = {"measurements": len(sess.clock_measurements()),
                           "fitted_offset_ms": getattr(fit, "offset_ns", 0) / 1e6,
                           "fitted_drift_ppm": getattr(fit, "drift_ppm", 0.0),
                           "true_offset_ms": world.true_offset_ns() / 1e6}
        return (f"{len(sess)} frames over {settings.record_s:.0f} s of virtual time, youBot-PC "
                f"clock measured {len(sess.clock_measurements())} times -> {session}")

    stage("record", record_stage)

    def dataset_stage() -> str:
        summary = build_dataset([session], dataset, label_source="ground_truth", to_camera=True,
                                image_size=(settings.input_width, settings.input_height),
                                split_pattern=settings.split_pattern)
        return summary.line()

    stage("dataset build", dataset_stage)

    def train_stage() -> str:
        res = train(dataset, model, cfg.train, progress=progress)
        return (f"{res.epochs_run} epochs, best {res.best_epoch}: validation "
                f"{res.val_pos_err_m:.3f} m / {res.val_yaw_err_deg:.1f} deg")

    stage("train", train_stage)

    def eval_stage() -> str:
        ev = evaluate(model, dataset, split="time_block", out_dir=evaldir)
        report.evaluation = ev.report
        m = ev.report["model"]
        lk = ev.report.get("baselines", {}).get("lookup_thumbnails_32x24")
        text = (f"time-block split: {m['position_m']['mean']:.3f} m / "
                f"{m['yaw_deg']['mean']:.1f} deg")
        if lk:
            text += (f" (lookup baseline {lk['position_m']['mean']:.3f} m / "
                     f"{lk['yaw_deg']['mean']:.1f} deg)")
        return f"{text} -> {evaldir}"

    stage("evaluate", eval_stage)

    # 6. the live runtime on a fresh stretch of the route, with fusion on and off.
    def live_stage(fusion: bool) -> Callable[[], str]:
        def run() -> str:
            poses: list[PoseEstimate] = []
            live_cfg = dataclasses.replace(cfg, camera=PluginSpec(
                "sim", {**cfg.camera.params, "fps": settings.live_fps}))
            summary = run_live(live_cfg, ctx, model, seconds=settings.live_s, fusion=fusion,
                               on_pose=poses.append)
            for source in sorted({p.source for p in poses}):
                sel = [p for p in poses if p.source == source]
                truth = [world.base_pose(p.t_ns) for p in sel]
                pos = position_error_m(np.array([(p.x, p.y) for p in sel]),
                                       np.array([(t.x, t.y) for t in truth]))
                yaw = yaw_error_deg(np.degrees([p.yaw for p in sel]),
                                    np.degrees([t.yaw for t in truth]))
                report.live.append(LiveErrors(
                    fusion, source, len(sel), float(pos.mean()), float(np.median(pos)),
                    float(yaw.mean()), summary.fps, summary.latency_mean_ms,
                    summary.dropped_stale))
                if source == "cnn":
                    for p, t in list(zip(sel, truth))[:: max(1, len(sel) // 5)]:
                        say(f"   pose x={p.x:6.2f} y={p.y:5.2f} yaw={math.degrees(p.yaw):7.1f}"
                            f"  truth x={t.x:6.2f} y={t.y:5.2f} "
                            f"yaw={math.degrees(t.yaw):7.1f}")
            return summary.line()
        return run

    stage("run (fusion off)", live_stage(False))
    stage("run (fusion on)", live_stage(True))

    report.artefacts = {"session": str(session), "dataset": str(dataset), "model": str(model),
                        "evaluation": str(evaldir),
                        "trajectory plot": str(dataset / "trajectory.png")}
    (out / "demo.json").write_text(json.dumps(report.to_dict(), indent=1, default=str) + "\n")
    report.artefacts["report"] = str(out / "demo.json")
    return report


def format_report(r: DemoReport) -> str:
    """The final table: artefacts, errors and timings."""
    st = r.settings
    lines = ["", f"settings: {st.record_s / 60:.0f} min recorded at {st.fps:g} fps, "
                 f"{st.architecture} network ({st.yaw_encoding} yaw) at "
                 f"{st.input_width}x{st.input_height}, {st.epochs} epochs at most",
             "", "artefacts:"]
    lines += [f"  {k:<16} {v}" for k, v in r.artefacts.items()]
    lines += ["", "errors (simulated lab; evaluation: camera pose, live: base pose):",
              f"  {'what':<34} {'mean pos':>9} {'median':>8} {'mean yaw':>9}"]
    ev = r.evaluation
    rows = [("model, time-block validation", ev.get("model")),
            ("lookup baseline, same split",
             ev.get("baselines", {}).get("lookup_thumbnails_32x24"))]
    for label, m in rows:
        if isinstance(m, dict) and "position_m" in m:
            lines.append(f"  {label:<34} {m['position_m']['mean']:>8.3f}m "
                         f"{m['position_m']['median']:>7.3f}m "
                         f"{m['yaw_deg']['mean']:>8.1f}°")
    for le in r.live:
        label = f"live {le.source} (fusion {'on' if le.fusion else 'off'})"
        lines.append(f"  {label:<34} {le.pos_mean_m:>8.3f}m {le.pos_median_m:>7.3f}m "
                     f"{le.yaw_mean_deg:>8.1f}°   n={le.count}, {le.fps:.0f} fps, "
                     f"{le.latency_mean_ms:.1f} ms")
    if r.settings.record_s < 900:
        lines += ["  (a short recording: too little data to localize well; this run only shows "
                  "that every stage works.", "   Run without --quick for meaningful errors.)"]
    lines += ["", "timings (wall clock):"]
    lines += [f"  {s.name:<22} {s.seconds:7.1f} s" for s in r.stages]
    lines.append(f"  {'total':<22} {sum(s.seconds for s in r.stages):7.1f} s")
    return "\n".join(lines)
