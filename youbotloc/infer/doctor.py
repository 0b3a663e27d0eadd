"""``youbotloc doctor`` checks for the live runtime: the model file, inference backend, sinks,
and the installed systemd service (unit, user, config, state, restarts, the STATUS line).

The model file is opened with :func:`youbotloc.infer.backends.open_model`, the function
``youbotloc run`` loads it with: every check ``run`` makes of a model file (metadata, external
data, input size, output shape), doctor makes the same way.
"""

from __future__ import annotations

import grp
import importlib.util
import math
import os
import pwd
import shutil
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path

from youbotloc import registry
from youbotloc.config import Config
from youbotloc.doctor import Check, Status
from youbotloc.errors import YoubotlocError
from youbotloc.localize.doctor import check_map
from youbotloc.model.io import ModelMeta

SERVICE = "youbotloc.service"
UNIT_DIRS = (Path("/etc/systemd/system"), Path("/lib/systemd/system"),
             Path("/usr/lib/systemd/system"))
INSTALL_HINT = "sudo deploy/install.sh --model MODEL (see docs/runtime.md)"

#: largest arm joint difference (rad) between the model's viewing pose and the config's
POSE_TOLERANCE_RAD = 0.05

Runner = Callable[[Sequence[str]], "subprocess.CompletedProcess[str]"]


def _run(cmd: Sequence[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(cmd), capture_output=True, text=True, timeout=10, check=False)


def _model_fix(path: Path) -> str:
    if path.suffix.lower() == ".onnx":
        pt = path.with_suffix(".pt")
        return (f"train a model with 'youbotloc train DATASET --out {pt}' and export it with "
                f"'youbotloc export {pt} --onnx {path}', or set runtime.model")
    return f"train one with 'youbotloc train DATASET --out {path}', or set runtime.model"


def model_checks(cfg: Config) -> list[Check]:
    """The model ``runtime.model`` names opens and runs as ``youbotloc run`` would open it
    (on the CPU), and matches the configured camera and viewing pose."""
    from youbotloc.infer.backends import open_model
    path = cfg.runtime.model
    name = f"model {path}"
    if not path.is_file():
        return [Check(name, "fail", "file not found", _model_fix(path))]
    try:
        model = open_model(path, cfg.runtime.backend, "cpu", threads=1)
    except ImportError as err:
        return [Check(name, "fail", f"cannot load: {err}", "install torch (see README Install)")]
    except YoubotlocError as err:
        return [Check(name, "fail", str(err), "retrain or re-export the model")]
    try:
        meta = model.meta
        ran = f", runs {model.run_path}" if model.run_path != path else ""
        quant = f" {model.quantization.describe()}" if model.quantization is not None else ""
        out = [Check(name, "ok", f"sha256 {model.short_hash}, {meta.architecture}, input "
                                 f"{meta.input_width}x{meta.input_height}, yaw "
                                 f"{meta.yaw_encoding}, {model.backend.name}{quant}{ran}")]
    finally:
        model.close()
    return out + _camera_checks(cfg, meta)


def _camera_checks(cfg: Config, meta: ModelMeta) -> list[Check]:
    params = cfg.camera.params
    problems = []
    for key in ("mode", "eye"):
        want, have = meta.camera.get(key), params.get(key)
        if want is not None and have is not None and str(want) != str(have):
            problems.append(f"camera {key} is {have!r}, model trained with {want!r}")
    mw, mh = meta.camera.get("width"), meta.camera.get("height")
    cw, ch = params.get("width"), params.get("height")
    if mw and mh and cw and ch and abs(mw / mh - cw / ch) > 0.02 * (mw / mh):
        problems.append(f"camera aspect {cw}x{ch} differs from the model's {mw}x{mh}")
    out = [Check("model matches camera", "fail" if problems else "ok", "; ".join(problems),
                 "use the camera settings the model was trained with, or retrain"
                 if problems else "")]
    viewing = cfg.arm_poses.get("viewing")
    if meta.arm_viewing_pose is not None and viewing is not None:
        worst = max(abs(a - b) for a, b in zip(meta.arm_viewing_pose, viewing))
        ok = worst <= POSE_TOLERANCE_RAD and len(meta.arm_viewing_pose) == len(viewing)
        out.append(Check("model viewing pose", "ok" if ok else "warn",
                         "" if ok else f"arm_poses.viewing differs from the model's by "
                         f"{math.degrees(worst):.1f} deg",
                         "" if ok else "set arm_poses.viewing to the pose the data was "
                         "recorded at, or retrain"))
    return out


def backend_checks(cfg: Config) -> list[Check]:
    """Which backend ``runtime.backend``/``device`` will get here, and whether it can."""
    rc = cfg.runtime
    out: list[Check] = []
    have_ort = importlib.util.find_spec("onnxruntime") is not None
    have_torch = importlib.util.find_spec("torch") is not None
    if have_ort:
        import onnxruntime as ort
        prov = ort.get_available_providers()
        gpu = [p for p in prov if p in ("TensorrtExecutionProvider", "CUDAExecutionProvider")]
        status: Status = "ok" if gpu or rc.device != "cuda" else "fail"
        out.append(Check("runtime backend onnxruntime", status,
                         f"{ort.__version__}, providers {', '.join(prov)}",
                         "" if status == "ok" else "install onnxruntime-gpu (JetPack wheel on "
                         "the Jetson) or set runtime.device: cpu"))
    elif rc.backend == "onnxruntime":
        out.append(Check("runtime backend onnxruntime", "fail", "onnxruntime is not installed",
                         "pip install 'youbotloc[onnx]' (onnxruntime-gpu on the Jetson)"))
    if rc.backend == "torch" or (rc.backend == "auto" and not have_ort) or \
            cfg.runtime.model.suffix != ".onnx":
        if not have_torch:
            status = "fail" if (rc.backend == "torch" or not have_ort) else "warn"
            out.append(Check("runtime backend torch", status, "torch is not installed",
                             "install the JetPack torch wheel (Jetson) or the CPU build, or "
                             "use an exported .onnx model"))
        elif rc.backend == "torch" or rc.device == "cuda":
            import torch
            cuda = torch.cuda.is_available()
            status = "fail" if rc.device == "cuda" and not cuda else "ok"
            out.append(Check("runtime backend torch", status,
                             f"{torch.__version__}, {'CUDA' if cuda else 'CPU only'}",
                             "" if status == "ok" else "CPU-only torch on a GPU machine: "
                             "install JetPack's torch (never the PyPI wheel on a Jetson)"))
    return out


def sink_checks(cfg: Config) -> list[Check]:
    out = []
    for i, spec in enumerate(cfg.sinks):
        name = f"sink {spec.plugin} (sinks[{i}])"
        try:
            cls = registry.load_device("sink", spec.plugin)
            registry.plugin_config(cls, spec.params, cfg.source,  # the params are valid
                                   ("sinks", i, "params"))
            reason = cls.check_available()
        except Exception as err:  # doctor reports, never crashes
            out.append(Check(name, "fail", str(err), "fix the sink's plugin name or params"))
            continue
        out.append(Check(name, "fail" if reason else "ok", reason or "",
                         "install what is named above, or remove the sink" if reason else ""))
    if not cfg.sinks:
        out.append(Check("sinks", "warn", "no sinks configured: poses go nowhere",
                         "add a sink (ros2, jsonl, udp) to the config"))
    return out


def _unit_path(unit_dirs: Sequence[Path]) -> Path | None:
    for d in unit_dirs:
        if (d / SERVICE).is_file():
            return d / SERVICE
    return None


def _capabilities(cfg: Config) -> set[str]:
    """The capabilities the configured base and arm plugins declare (``Device.capabilities``);
    a plugin that does not load declares none here (the plugin check reports it)."""
    out: set[str] = set()
    for kind, spec in (("base", cfg.base), ("arm", cfg.arm)):
        try:
            out.update(registry.load_device(kind, spec.plugin).capabilities)
        except YoubotlocError:
            continue
    return out


def _show(run: Runner) -> dict[str, str]:
    r = run(["systemctl", "show", SERVICE, "--no-pager", "-p",
             "LoadState,ActiveState,SubState,UnitFileState,NRestarts,StatusText,ExecMainStatus,"
             "Result,WatchdogUSec,User"])
    out = {}
    for line in r.stdout.splitlines():
        k, _, v = line.partition("=")
        out[k] = v
    return out


def service_checks(cfg: Config, *, run: Runner = _run, unit_dirs: Sequence[Path] = UNIT_DIRS,
                   systemd_running: bool | None = None) -> list[Check]:
    """Is the runtime installed as a service, healthy, and set up the way install.sh does it."""
    unit = _unit_path(unit_dirs)
    if unit is None:
        return [Check("service youbotloc", "skip", "not installed as a service",
                      INSTALL_HINT)]
    out = []
    text = unit.read_text(errors="replace")
    exec_line = next((ln.split("=", 1)[1] for ln in text.splitlines()
                      if ln.startswith("ExecStart=")), "")
    exe = exec_line.split()[0] if exec_line else ""
    if not exe or not os.access(exe, os.X_OK):
        out.append(Check("service executable", "fail", f"{exe or 'no ExecStart'} is missing",
                         "run deploy/install.sh again (it creates the virtualenv)"))
    else:
        out.append(Check("service executable", "ok", exe))
    cfg_path = Path("/etc/youbotloc/robot.yaml")
    if "-c " in exec_line:
        cfg_path = Path(exec_line.split("-c ", 1)[1].split()[0])
    if not cfg_path.is_file():
        out.append(Check("service config", "fail", f"{cfg_path} missing",
                         f"copy your robot.yaml to {cfg_path}"))
    else:
        out.append(Check("service config", "ok", str(cfg_path)))
    try:
        pw = pwd.getpwnam("youbotloc")
        groups = {g.gr_name for g in grp.getgrall() if "youbotloc" in g.gr_mem}
        missing = {"video", "dialout"} - groups
        out.append(Check("service user youbotloc", "warn" if missing else "ok",
                         f"home {pw.pw_dir}" + (f", not in {', '.join(sorted(missing))}"
                                                if missing else ""),
                         "sudo usermod -a -G video,dialout youbotloc" if missing else ""))
    except KeyError:
        out.append(Check("service user youbotloc", "fail", "no such user", INSTALL_HINT))
    dropin = unit.parent / f"{SERVICE}.d" / "ethercat.conf"
    if "CAP_NET_RAW" in _capabilities(cfg) and not dropin.is_file():
        out.append(Check("service CAP_NET_RAW", "fail", "the config uses EtherCAT but the "
                         "service has no CAP_NET_RAW", "sudo deploy/install.sh (adds the "
                         "ethercat.conf drop-in)"))
    if systemd_running is None:
        systemd_running = Path("/run/systemd/system").is_dir() and bool(shutil.which("systemctl"))
    if not systemd_running:
        out.append(Check("service state", "skip", "systemd is not running here"))
        return out
    st = _show(run)
    active, sub = st.get("ActiveState", "?"), st.get("SubState", "?")
    restarts = int(st.get("NRestarts", "0") or 0)
    if active == "active":
        detail = f"running ({sub})" + (f": {st['StatusText']}" if st.get("StatusText") else "")
        out.append(Check("service state", "warn" if restarts else "ok",
                         detail + (f", restarted {restarts} times" if restarts else ""),
                         "see why: journalctl -u youbotloc -b" if restarts else ""))
    elif active in ("activating", "reloading"):
        out.append(Check("service state", "warn", f"{active} ({sub})",
                         "wait for the model to load; journalctl -u youbotloc -f"))
    else:
        enabled = st.get("UnitFileState", "")
        out.append(Check("service state", "fail" if active == "failed" else "warn",
                         f"{active} ({st.get('Result', '')}), {enabled}",
                         "journalctl -u youbotloc -b -n 50; then sudo systemctl restart "
                         "youbotloc"))
    return out


def localizer_checks(cfg: Config) -> list[Check]:
    """The map ``runtime.localizer`` names loads (the same check ``run`` makes), with its
    pinned SHA-256; nothing when the localizer is off."""
    lc = cfg.runtime.localizer
    if not lc.enabled:
        return []
    if lc.map is None:
        return [Check("runtime map", "fail", "runtime.localizer is enabled but names no map",
                      "set runtime.localizer.map (youbotloc map build DATASET --out MAP.npz)")]
    ok, detail = check_map(lc.map, lc.map_sha256)
    return [Check("runtime map", "ok" if ok else "fail", detail,
                  "" if ok else "rebuild it with 'youbotloc map build' and pin the new "
                  "runtime.localizer.map_sha256 ('youbotloc map info MAP')")]


def runtime_checks(cfg: Config) -> list[Check]:
    """The model, map, backend and sink checks (registered in
    :data:`youbotloc.cli.doctor.PROVIDERS`, before each sink plugin's own checks and then
    :func:`service_checks`)."""
    return model_checks(cfg) + localizer_checks(cfg) + backend_checks(cfg) + sink_checks(cfg)
