"""The whole pipeline on the simulated youBot: ``youbotloc demo`` and ``bench/accuracy.py``.

1. bring the simulated arm from ``rest`` to the ``viewing`` pose with the ``arm-pose`` logic,
2. record a session in virtual time (the simulated youBot PC's clock offset and drift corrected
   by timesync), both eyes of the simulated ZED,
3. build a dataset labelled from the simulator's ground truth, moved to the camera pose, with
   the right eye, the intrinsics and each frame's 6-DoF camera pose,
4. train the pose CNN,
5. build the stereo map from the split's fit rows (train + select, never test),
6. evaluate on the time-block split's test rows: the CNN, the geometric localizer (single
   frames, no prior) and the lookup baseline,
7. run the live runtime on a freshly driven stretch of the route with the full localizer (CNN +
   map + fusion with odometry), scoring every path against the simulator's truth.

``--no-map`` (``DemoSettings.localizer = False``) runs the CNN-only pipeline of before: mono
recording, no map, live runs with fusion off and on.

This module sits at the CLI level of the import order: it uses every part of the package and
nothing imports it except the CLI and the benchmarks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

from youbotloc import registry
from youbotloc.arm_pose.motion import move_to
from youbotloc.config import Config, DemoConfig, PluginSpec, default_config
from youbotloc.dataset.build import build_dataset
from youbotloc.dataset.format import Dataset
from youbotloc.dataset.plot import can_plot
from youbotloc.errors import UsageError
from youbotloc.evaluate.metrics import summarise
from youbotloc.evaluate.model import evaluate
from youbotloc.extras import require
from youbotloc.files import atomic_path
from youbotloc.geometry import position_error_m, yaw_error_deg
from youbotloc.infer.runtime import run_live
from youbotloc.localize.calibrate import describe
from youbotloc.localize.map import build_map
from youbotloc.model.train import train
from youbotloc.record.recorder import record_session
from youbotloc.record.session import Session
from youbotloc.registry import DeviceContext
from youbotloc.sim.world import SimWorld, get_world
from youbotloc.types import PoseEstimate

#: the sizes of each stage: the ``demo`` section (:class:`~youbotloc.config.DemoConfig`),
#: with its presets ``quick()``, ``full()`` and ``accuracy()``
DemoSettings = DemoConfig

#: the set-up the demo ran with, in its output folder (``youbotloc -c OUT/config.yaml ...``)
CONFIG_FILE = "config.yaml"
#: the printed run command's live view: Foxglove's default WebSocket port, and how long it runs
VIEWER_PORT = 8765
NEXT_RUN_S = 60
#: where the evaluation's MCAP file (the views of every test frame) is looked for
EVALUATION_MCAP = ("evaluation.mcap", "evaluation/evaluation.mcap")


@dataclass
class StageTime:
    name: str
    seconds: float
    detail: str = ""


@dataclass
class PathErrors:
    """One path's errors against the truth: mean / median / p95 and the share of frames
    within 5 cm and 5 deg (of the frames the path gave a pose for; ``coverage`` is that
    share of the frames it was asked about)."""

    count: int
    pos_mean_m: float
    pos_median_m: float
    pos_p95_m: float
    yaw_mean_deg: float
    yaw_median_deg: float
    yaw_p95_deg: float
    within_5cm_5deg: float
    coverage: float = 1.0

    @classmethod
    def from_summary(cls, m: dict[str, Any], asked: int | None = None) -> PathErrors:
        """From :func:`youbotloc.evaluate.metrics.summarise` (as ``evaluate`` reports it)."""
        nan = float("nan")
        n = int(m.get("frames", 0))
        p, y = m.get("position_m") or {}, m.get("yaw_deg") or {}

        def get(d: dict[str, Any], k: str) -> float:
            v = d.get(k)
            return float(v) if isinstance(v, (int, float)) else nan
        within = m.get("within_5cm_5deg")
        return cls(n, get(p, "mean"), get(p, "median"), get(p, "p95"), get(y, "mean"),
                   get(y, "median"), get(y, "p95"),
                   float(within) if isinstance(within, (int, float)) else nan,
                   n / asked if asked else 1.0)

    @classmethod
    def of(cls, pos_m: np.ndarray, yaw_deg: np.ndarray, asked: int | None = None
           ) -> PathErrors:
        return cls.from_summary(summarise(pos_m, yaw_deg), asked)


@dataclass
class LiveErrors:
    """Errors of the live poses of one path against the simulator's truth (``base_link``'s
    planar pose). ``compute_ms_mean`` is wall-clock compute per model/localizer call
    (``time.perf_counter``), ``latency_mean_ms`` capture-to-publication on the world's clock
    (virtual time in the demo)."""

    fusion: bool
    source: str
    count: int
    pos_mean_m: float
    pos_median_m: float
    yaw_mean_deg: float
    fps: float
    latency_mean_ms: float
    dropped_stale: int
    errors: PathErrors | None = None
    compute_ms_mean: float = float("nan")
    localizer: bool = False


@dataclass
class NextStep:
    """One thing to do next with what the demo made: a command line to run (``command``,
    quoted for a POSIX shell) or a file to open in an app (``opens``)."""

    what: str
    command: str = ""
    opens: str = ""


@dataclass
class DemoReport:
    out: Path
    settings: DemoSettings
    stages: list[StageTime] = field(default_factory=list)
    artefacts: dict[str, str] = field(default_factory=dict)
    evaluation: dict[str, Any] = field(default_factory=dict)
    live: list[LiveErrors] = field(default_factory=list)
    timesync: dict[str, Any] = field(default_factory=dict)
    #: the test-split rows of the table: CNN, geometric (no prior), lookup baseline
    offline: dict[str, PathErrors] = field(default_factory=dict)
    #: map facts (path, sha256, keyframes, size) and the geometric rejections offline / live
    map: dict[str, Any] = field(default_factory=dict)
    live_summary: dict[str, Any] = field(default_factory=dict)
    #: the commands that work with what the demo made (printed at the end)
    next: list[NextStep] = field(default_factory=list)
    #: the set-up the demo ran with (``config.yaml`` holds it; not in ``demo.json``)
    config: Config | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(dataclasses.replace(self, config=None))
        d.pop("config")
        d["out"] = str(self.out)
        return d


def demo_config(base: Config | None, settings: DemoSettings) -> Config:
    """The simulated set-up the demo runs: every device ``sim``, the camera at ``fps``, and
    each stage's section as the stage runs it (the labels, the split, the network, the map's
    keyframe bound, the evaluation's split)."""
    cfg = base or default_config()
    for kind, spec in (("base", cfg.base), ("arm", cfg.arm), ("camera", cfg.camera)):
        if spec.plugin != "sim":
            raise UsageError(f"the demo runs on the simulated robot only, but {kind} is "
                             f"{spec.plugin!r} in {cfg.source.name}")
    cam_params = dict(cfg.camera.params)
    cam_params.setdefault("fps", settings.fps)
    if settings.localizer:
        cam_params.setdefault("stereo", True)  # the map is built on the right eye too
        cam_params.setdefault("scale", settings.camera_scale)
    train = dataclasses.replace(
        cfg.train, architecture=settings.architecture, arch_params=dict(settings.arch_params),
        input_width=settings.input_width, input_height=settings.input_height,
        yaw_encoding=settings.yaw_encoding, epochs=settings.epochs,
        batch_size=settings.batch_size, patience=settings.patience,
        learning_rate=settings.learning_rate, augment=settings.augmenting, split="time_block",
        seed=settings.seed, device="cpu")
    recorder = dataclasses.replace(cfg.recorder, base_rate_hz=settings.base_rate_hz)
    # with the map, frames are stored at the camera's size (the map needs the detail;
    # training resizes to the network input itself)
    dataset_build = dataclasses.replace(
        cfg.dataset_build, label_source="ground_truth", base_frame=False,
        image_size=None if settings.localizer else
        f"{settings.input_width}x{settings.input_height}",
        split=dataclasses.replace(cfg.dataset_build.split, pattern=settings.split_pattern))
    runtime = dataclasses.replace(cfg.runtime, backend="torch", device="cpu")
    return dataclasses.replace(
        cfg, camera=PluginSpec("sim", cam_params), sinks=[], train=train, runtime=runtime,
        recorder=recorder, dataset_build=dataset_build,
        map=dataclasses.replace(cfg.map, max_keyframes=min(cfg.map.max_keyframes,
                                                           settings.map_max_keyframes)),
        evaluate=dataclasses.replace(cfg.evaluate, split="time_block", device="cpu"),
        sim=dataclasses.replace(cfg.sim, seed=settings.seed, realtime=False))


@dataclass
class DemoRun:
    """What every stage of one demo run shares: the settings and config, the device context
    and its simulated world, the files' paths, and the report the stages fill in."""

    settings: DemoSettings
    cfg: Config
    ctx: DeviceContext
    world: SimWorld
    report: DemoReport
    log: TextIO | None
    progress: bool
    #: matplotlib is there: the dataset's, the training's and the evaluation's plots are made
    plots: bool = True
    #: where each stage writes, under ``report.out``
    session: Path = field(init=False)
    dataset: Path = field(init=False)
    model: Path = field(init=False)
    evaldir: Path = field(init=False)
    mapfile: Path = field(init=False)
    config: Path = field(init=False)

    def __post_init__(self) -> None:
        out = self.report.out
        self.session, self.dataset, self.model = out / "session", out / "dataset", out / "model.pt"
        self.evaldir, self.mapfile = out / "evaluation", out / "map.npz"
        self.config = out / CONFIG_FILE

    def say(self, msg: str) -> None:
        if self.log is not None:
            print(msg, file=self.log, flush=True)

    def stage(self, name: str, fn: Callable[[DemoRun], str]) -> None:
        """Run one stage, print its one-line result and keep its wall-clock time."""
        self.say(f"== {name}")
        t0 = time.monotonic()
        detail = fn(self)
        self.report.stages.append(StageTime(name, time.monotonic() - t0, detail))
        self.say(f"   {detail} ({time.monotonic() - t0:.1f} s)")


def run_demo(out: str | Path, settings: DemoSettings | None = None, *,
             config: Config | None = None, log: TextIO | None = None, overwrite: bool = False,
             progress: bool = False) -> DemoReport:
    """Run the six stages into ``out`` and return what they measured.

    Args:
        settings: the sizes of each stage (default: ``config``'s ``demo`` section).
        config: the set-up (default: the embedded simulated youBot); its ``map`` and
            ``localizer`` sections are the map's.
    """
    if settings is None:
        settings = (config or default_config()).demo
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise UsageError(f"{out} already exists and is not empty (choose another --out or "
                         "pass --overwrite)")
    cfg = demo_config(config, settings)
    # every extra the stages need, before the first one: without matplotlib the plots are
    # skipped (one warning), not the demo; torch trains and runs the network
    plots = can_plot("the demo's plots (trajectory, loss curves, evaluation)")
    require(["torch"], "the demo")
    out.mkdir(parents=True, exist_ok=True)
    ctx = DeviceContext.for_config(cfg)
    run = DemoRun(settings, cfg, ctx, get_world(ctx), DemoReport(out=out, settings=settings), log,
                  progress, plots)
    run.stage("arm-pose go viewing", _arm_stage)
    run.stage("record", _record_stage)
    run.stage("dataset build", _dataset_stage)
    run.stage("train", _train_stage)
    if settings.localizer:
        run.stage("map build", _map_stage)
    run.stage("evaluate", _eval_stage)
    if settings.localizer:
        run.stage("run (CNN + map + fusion)", _live_stage(True, True))
    else:
        run.stage("run (fusion off)", _live_stage(False, False))
        run.stage("run (fusion on)", _live_stage(True, False))
    return _write_report(run)


def _arm_stage(run: DemoRun) -> str:
    """1. The arm starts folded (rest) and goes to the viewing pose with the arm-pose logic."""
    cfg, ctx, world = run.cfg, run.ctx, run.world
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


def _record_stage(run: DemoRun) -> str:
    """2. A session recorded in virtual time, the youBot PC's clock measured."""
    settings, session = run.settings, run.session
    record_session(run.cfg, run.ctx, session, settings.record_s, drive="route")
    sess = Session.open(session)
    fit = sess.clock_model()  # against the simulator's clock, both at one instant
    run.report.timesync = {"measurements": len(sess.clock_measurements()),
                           **(fit.against(run.world.true_offset_ns) if fit is not None else {})}
    err = run.report.timesync.get("offset_error_ms")
    return (f"{len(sess)} frames over {settings.record_s:.0f} s of virtual time, youBot-PC "
            f"clock measured {len(sess.clock_measurements())} times"
            + (f" (the fit's offset {abs(err) * 1e3:.1f} us from the true one)"
               if err is not None else "")
            + f" -> {session}")


def _dataset_stage(run: DemoRun) -> str:
    """3. The dataset, labelled from the simulator's ground truth at the camera pose."""
    summary = build_dataset([run.session], run.dataset, run.cfg.dataset_build,
                            plot=run.cfg.dataset_build.plot and run.plots)
    return summary.line()


def _train_stage(run: DemoRun) -> str:
    """4. The pose CNN."""
    res = train(run.dataset, run.model, run.cfg.train, progress=run.progress, curves=run.plots)
    return (f"{res.epochs_run} epochs, best {res.best_epoch}: select rows "
            f"{res.val_pos_err_m:.3f} m / {res.val_yaw_err_deg:.1f} deg")


def _map_stage(run: DemoRun) -> str:
    """5. The stereo map from the split's fit rows (train + select, never a test row)."""
    cfg, mapfile = run.cfg, run.mapfile
    ds = Dataset.open(run.dataset)
    sp = ds.split("time_block")  # train + select: never a test row
    info = build_map(ds, sp.fit_rows, mapfile, config=cfg.map, split_kind="time_block",
                     select_rows=sp.select, localizer=cfg.localizer)
    calibration = "\n   ".join(describe(info.calibration))
    run.report.map = {"path": str(info.path), "sha256": info.sha256, "frames": info.frames,
                      "keyframes": info.keyframes, "points": info.points, "bytes": info.bytes,
                      "depth_source": info.depth_source,
                      "mb_per_1000_frames": info.mb_per_1000_frames,
                      "calibration": info.calibration}
    return (f"{info.keyframes} keyframes, {info.points} points ({info.depth_source} depth) "
            f"from {info.frames} fit frames, {info.bytes / 1e6:.1f} MB -> {mapfile}\n   "
            + calibration)


def _eval_stage(run: DemoRun) -> str:
    """6. The time-block split's test rows: the CNN, the geometric localizer (single frames, no
    prior) and the lookup baseline."""
    report, localizer = run.report, run.settings.localizer
    ev = evaluate(run.model, run.dataset, run.cfg.evaluate, out_dir=run.evaldir,
                  plots=run.cfg.evaluate.plots and run.plots,
                  map_path=run.mapfile if localizer else None, localizer=run.cfg.localizer)
    report.evaluation = ev.report
    m = ev.report["model"]
    report.offline["CNN"] = PathErrors.from_summary(m)
    lk = ev.report.get("baselines", {}).get("lookup_thumbnails_32x24")
    text = (f"time-block test rows: CNN {m['position_m']['mean']:.3f} m / "
            f"{m['yaw_deg']['mean']:.1f} deg")
    methods, mp = ev.report.get("methods", {}), ev.report.get("map", {})
    if localizer and "geometric" in methods:
        geo = PathErrors.from_summary(methods["geometric"], asked=mp.get("frames"))
        report.offline["geometric (no prior)"] = geo
        fb = (ev.report.get("fallback") or {}).get("source") or "none"
        report.offline[f"published (fix, else {fb})"] = PathErrors.from_summary(
            methods["fused"])
        report.map["offline"] = mp
        text += (f", geometric {geo.pos_mean_m:.3f} m / {geo.yaw_mean_deg:.2f} deg on "
                 f"{geo.coverage:.0%} of frames")
    if lk:
        text += (f" (lookup baseline {lk['position_m']['mean']:.3f} m / "
                 f"{lk['yaw_deg']['mean']:.1f} deg)")
    return f"{text} -> {run.evaldir}"


def _live_stage(fusion: bool, localizer: bool) -> Callable[[DemoRun], str]:
    """7. The live runtime on a freshly driven stretch of the route, every path scored
    against the simulator's truth."""
    def stage(run: DemoRun) -> str:
        settings, report = run.settings, run.report
        poses: list[PoseEstimate] = []
        summary = run_live(live_config(run, fusion, localizer), run.ctx, run.model,
                           seconds=settings.live_s, fusion=fusion, localizer=localizer,
                           on_pose=poses.append)
        if localizer:
            report.live_summary = summary.to_dict()
        _score_live(run, poses, summary, fusion, localizer)
        return summary.line()
    return stage


def live_config(run: DemoRun, fusion: bool, localizer: bool) -> Config:
    """The set-up of a live stage: the demo's, with the camera at ``live_fps`` and the
    runtime on the demo's model (and its map, pinned by its SHA-256)."""
    cfg = run.cfg
    rc = dataclasses.replace(cfg.runtime, model=run.model, fusion=dataclasses.replace(
        cfg.runtime.fusion, enabled=fusion))
    if localizer:
        rc = dataclasses.replace(rc, localizer=dataclasses.replace(
            rc.localizer, enabled=True, map=run.mapfile,
            map_sha256=run.report.map.get("sha256")))
    return dataclasses.replace(cfg, runtime=rc, camera=PluginSpec(
        "sim", {**cfg.camera.params, "fps": run.settings.live_fps}))


def effective_config(run: DemoRun) -> Config:
    """The set-up the demo ran with, as ``config.yaml`` holds it: its last live stage's (the
    camera at ``live_fps``, the runtime on the model and the map), the sections of every stage
    before it as they ran (the recording's camera rate is ``demo.fps``)."""
    return live_config(run, True, run.settings.localizer)


def write_config(cfg: Config, path: Path) -> None:
    """``cfg`` as a YAML file that ``youbotloc -c PATH`` reads back to the same set-up,
    written atomically."""
    head = (f"# The set-up `youbotloc demo` ran with (the live stage's camera rate; the "
            f"recording's is demo.fps).\n# Use it with the demo's artefacts: youbotloc -c "
            f"{shlex.quote(str(path))} run --seconds 60\n")
    with atomic_path(path) as tmp:
        tmp.write_text(head + yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def _score_live(run: DemoRun, poses: list[PoseEstimate], summary: Any, fusion: bool,
                localizer: bool) -> None:
    """The live poses by source (and the fused ones on odometry alone) against the truth."""
    groups: dict[str, list[PoseEstimate]] = {}
    for p in poses:
        groups.setdefault(p.source, []).append(p)
        if p.source == "fused" and p.fix_source == "odometry":
            groups.setdefault("odometry only", []).append(p)
    for source in sorted(groups):
        sel = groups[source]
        truth = [run.world.base_pose(p.t_ns) for p in sel]
        pos = position_error_m(np.array([(p.x, p.y) for p in sel]),
                               np.array([(t.x, t.y) for t in truth]))
        yaw = yaw_error_deg(np.degrees([p.yaw for p in sel]),
                            np.degrees([t.yaw for t in truth]))
        comp = [p.compute_ns / 1e6 for p in sel if p.compute_ns > 0]
        run.report.live.append(LiveErrors(
            fusion, source, len(sel), float(pos.mean()), float(np.median(pos)),
            float(yaw.mean()), summary.fps,
            float(np.mean([p.latency_ns for p in sel])) / 1e6, summary.dropped_stale,
            PathErrors.of(pos, yaw), float(np.mean(comp)) if comp else float("nan"),
            localizer))
        if source == "cnn":
            for p, t in list(zip(sel, truth))[:: max(1, len(sel) // 5)]:
                run.say(f"   pose x={p.x:6.2f} y={p.y:5.2f} yaw={math.degrees(p.yaw):7.1f}"
                        f"  truth x={t.x:6.2f} y={t.y:5.2f} "
                        f"yaw={math.degrees(t.yaw):7.1f}")


def next_steps(run: DemoRun) -> list[NextStep]:
    """The commands that work with what the demo made: run the model (and the map) on the
    simulated robot with the live view, open the evaluation's MCAP file when there is one,
    and retrain the network at twice the size (rebuilding the dataset first when its stored
    frames are smaller than that)."""
    def q(p: Path | str) -> str:
        return shlex.quote(str(p))

    st, out = run.settings, run.report.out
    yb = f"youbotloc -c {q(run.config)}"
    what = "the model and the map" if st.localizer else "the model"
    steps = [NextStep(
        f"run {what} on the simulated robot, the live view in Foxglove at "
        f"ws://localhost:{VIEWER_PORT} (the viewer extra)",
        f"{yb} run --model {q(run.model)}"
        + (f" --map {q(run.mapfile)}" if st.localizer else "")
        + f" --viewer {VIEWER_PORT} --seconds {NEXT_RUN_S}")]
    mcap = next((out / n for n in EVALUATION_MCAP if (out / n).is_file()), None)
    if mcap is not None:
        steps.append(NextStep("browse the evaluation frame by frame in Foxglove (Open local "
                              "file; the layout: deploy/foxglove/youbotloc.json)", opens=str(mcap)))
    w, h = 2 * st.input_width, 2 * st.input_height
    size, model = f"{w}x{h}", out / f"model-{w}x{h}.pt"
    dw, dh = Dataset.open(run.dataset).image_size
    dataset = run.dataset
    if dw < w or dh < h:
        dataset = out / f"dataset-{size}"
        steps.append(NextStep(f"rebuild the dataset at {size} (its frames are {dw}x{dh})",
                              f"{yb} dataset build {q(run.session)} --out {q(dataset)} "
                              f"--image-size {size}"))
    frames = "" if dataset != run.dataset else f"; the dataset's frames are {dw}x{dh}"
    steps.append(NextStep(f"retrain the network at {size} (it was {st.input_width}x"
                          f"{st.input_height}{frames})",
                          f"{yb} train {q(dataset)} --out {q(model)} --input-size {size}"))
    return steps


def _write_report(run: DemoRun) -> DemoReport:
    """The artefacts' paths, ``config.yaml`` (the set-up it ran with), the next commands and
    ``demo.json``."""
    report, out = run.report, run.report.out
    report.artefacts = {"session": str(run.session), "dataset": str(run.dataset),
                        "model": str(run.model), "evaluation": str(run.evaldir)}
    if (run.dataset / "trajectory.png").is_file():
        report.artefacts["trajectory plot"] = str(run.dataset / "trajectory.png")
    if run.settings.localizer:
        report.artefacts["map"] = str(run.mapfile)
    report.config = effective_config(run)
    write_config(report.config, run.config)
    report.artefacts["config"] = str(run.config)
    report.next = next_steps(run)
    with atomic_path(out / "demo.json") as tmp:
        tmp.write_text(json.dumps(report.to_dict(), indent=1, default=str) + "\n")
    report.artefacts["report"] = str(out / "demo.json")
    return report


def _lookup_row(ev: dict[str, Any]) -> PathErrors | None:
    """The lookup baseline from evaluate's report."""
    m = ev.get("baselines", {}).get("lookup_thumbnails_32x24")
    if not isinstance(m, dict) or "position_m" not in m:
        return None
    return PathErrors.from_summary(m)


def _fmt(v: float, spec: str, unit: str = "") -> str:
    return "n/a" if not math.isfinite(v) else f"{v:{spec}}{unit}"


def format_report(r: DemoReport) -> str:
    """The final table: artefacts, every path's errors against the lookup, and timings."""
    st = r.settings
    lines = ["", f"settings: {st.record_s / 60:.0f} min recorded at {st.fps:g} fps, "
                 f"{st.architecture} network ({st.yaw_encoding} yaw) at "
                 f"{st.input_width}x{st.input_height}, {st.epochs} epochs at most"
                 + (f", stereo map of at most {st.map_max_keyframes} keyframes"
                    if st.localizer else ""),
             "", "artefacts:"]
    lines += [f"  {k:<16} {v}" for k, v in r.artefacts.items()]
    head = (f"  {'path':<41} {'n':>5} {'mean pos':>9} {'median':>8} {'p95':>8} "
            f"{'mean yaw':>9} {'p95 yaw':>8} {'5cm/5°':>7} {'compute':>9} {'latency':>9}")
    lines += ["", "errors (simulated lab; offline: test rows of the time-block split, camera "
                  "pose; live: base pose against the simulator's truth):", head]

    def row(label: str, e: PathErrors | None, compute: str = "", latency: str = "") -> None:
        if e is None:
            return
        cov = f" ({e.coverage:.0%} of frames)" if e.coverage < 1.0 else ""
        lines.append(f"  {label:<41} {e.count:>5} {_fmt(e.pos_mean_m, '8.3f', 'm'):>9} "
                     f"{_fmt(e.pos_median_m, '7.3f', 'm'):>8} {_fmt(e.pos_p95_m, '7.3f', 'm'):>8} "
                     f"{_fmt(e.yaw_mean_deg, '8.2f', '°'):>9} "
                     f"{_fmt(e.yaw_p95_deg, '7.2f', '°'):>8} "
                     f"{_fmt(100 * e.within_5cm_5deg, '6.0f', '%'):>7} {compute:>9} "
                     f"{latency:>9}{cov}")

    for label, e in r.offline.items():
        row(f"offline {label}", e)
    row("offline lookup baseline (32x24)", _lookup_row(r.evaluation))
    for le in r.live:
        mode = ("CNN + map + fusion" if le.localizer else
                f"fusion {'on' if le.fusion else 'off'}")
        comp = "" if not math.isfinite(le.compute_ms_mean) else f"{le.compute_ms_mean:.1f} ms"
        row(f"live {le.source} ({mode})", le.errors, comp, f"{le.latency_mean_ms:.1f} ms")
    lines.append("  (compute: wall-clock time of each model / localizer call; latency: capture "
                 "to publication on the world's clock, virtual time here)")
    ls = r.live_summary
    if ls.get("geometric_attempts"):
        rej = ", ".join(f"{k} {v}" for k, v in sorted(ls.get("geometric_rejected", {}).items()))
        lines.append(f"  live geometric: {ls['geometric_attempts']} frames localized "
                     f"({ls['geometric_rate_hz']:.1f}/s), {ls['geometric_fused']} fused"
                     + (f", rejected: {rej}" if rej else ""))
    off = r.map.get("offline")
    if isinstance(off, dict) and off.get("rejected"):
        rej = ", ".join(f"{k} {v}" for k, v in sorted(off["rejected"].items()))
        lines.append(f"  offline geometric: {off.get('accepted', 0)} of {off.get('frames', 0)} "
                     f"test frames accepted; rejected: {rej}")
    if r.settings.record_s < 900:
        lines += ["  (a short recording: too little data to localize well; this run only shows "
                  "that every stage works.", "   Run without --quick for meaningful errors.)"]
    lines += ["", "timings (wall clock):"]
    lines += [f"  {s.name:<26} {s.seconds:7.1f} s" for s in r.stages]
    lines.append(f"  {'total':<26} {sum(s.seconds for s in r.stages):7.1f} s")
    if r.next:
        lines += ["", "next: each command works with what this demo made:"]
        for step in r.next:
            lines.append(f"  {step.what}:")
            lines.append(f"    $ {step.command}" if step.command else f"    {step.opens}")
    return "\n".join(lines)
