"""``youbotloc doctor`` checks for the model file named by ``runtime.model``."""

from __future__ import annotations

import math

from youbotloc.config import Config
from youbotloc.doctor import Check
from youbotloc.errors import YoubotlocError

#: largest arm joint difference (rad) between the model's viewing pose and the config's
POSE_TOLERANCE_RAD = 0.05


def doctor_checks(cfg: Config) -> list[Check]:
    """The model file exists, loads, and matches the configured camera and viewing pose."""
    path = cfg.runtime.model
    name = f"model {path}"
    if not path.is_file():
        return [Check(name, "fail", "file not found",
                      "train one with 'youbotloc train DATASET --out "
                      f"{path}' or set runtime.model")]
    try:
        from youbotloc.model.io import load_model, read_meta
        meta = read_meta(path)
        if path.suffix.lower() != ".onnx":
            load_model(path)
    except ImportError as err:
        return [Check(name, "fail", f"cannot load: {err}", "install torch (see README Install)")]
    except YoubotlocError as err:
        return [Check(name, "fail", str(err), "retrain or re-export the model")]
    out = [Check(name, "ok", f"{meta.architecture}, input {meta.input_width}x"
                             f"{meta.input_height}, yaw {meta.yaw_encoding}")]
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
    out.append(Check("model matches camera", "fail" if problems else "ok", "; ".join(problems),
                     "use the camera settings the model was trained with, or retrain"
                     if problems else ""))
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
