"""``youbotloc doctor``: check a set-up and say what is wrong and how to fix it.

Each area of the package contributes a ``doctor_checks(config) -> list[Check]`` function;
they are listed in :data:`PROVIDERS` and run in order.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable, Iterable

from youbotloc.cli.common import config_from_args
from youbotloc.config import Config
from youbotloc.doctor import Check

PROVIDERS = [
    "youbotloc.cli.doctor:config_checks",
    "youbotloc.sim.doctor:doctor_checks",
    "youbotloc.drivers.doctor:doctor_checks",
    "youbotloc.drivers.camera.doctor:doctor_checks",
    "youbotloc.timesync.doctor:doctor_checks",
    "youbotloc.record.doctor:doctor_checks",
    "youbotloc.arm_pose.doctor:doctor_checks",
    "youbotloc.infer.doctor:doctor_checks",
]


def config_checks(cfg: Config) -> list[Check]:
    from youbotloc import registry
    out = []
    for kind, spec in (("base", cfg.base), ("arm", cfg.arm), ("camera", cfg.camera)):
        try:
            cls = registry.load(kind, spec.plugin)
            reason = cls.check_available() if hasattr(cls, "check_available") else None
        except Exception as err:  # doctor reports, never crashes
            out.append(Check(f"{kind} plugin {spec.plugin}", "fail", str(err),
                             "install the extra named above or choose another plugin"))
            continue
        if reason:
            out.append(Check(f"{kind} plugin {spec.plugin}", "fail", reason,
                             "install the extra named above or choose another plugin"))
        else:
            out.append(Check(f"{kind} plugin {spec.plugin}", "ok"))
    return out


def _providers() -> Iterable[Callable[[Config], list[Check]]]:
    for target in PROVIDERS:
        module_name, _, fn = target.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name and module_name.startswith(err.name):
                continue
            raise
        yield getattr(module, fn)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check the set-up and say how to fix what is wrong",
                       description="Check devices, permissions, clock offset, model file, arm "
                                   "pose and the installed service; exit 1 if any check fails.")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    print(f"config: {cfg.source.name}")
    failed = 0
    for provider in _providers():
        try:
            checks = provider(cfg)
        except Exception as err:  # a broken check must not hide the others
            checks = [Check(getattr(provider, "__module__", "check"), "fail",
                            f"the check itself failed: {err}")]
        for c in checks:
            mark = {"ok": "ok  ", "warn": "warn", "fail": "FAIL", "skip": "skip"}[c.status]
            line = f"[{mark}] {c.name}"
            if c.detail:
                line += f": {c.detail}"
            print(line)
            if c.status in ("fail", "warn") and c.fix:
                print(f"       fix: {c.fix}")
            failed += c.status == "fail"
    print(f"{failed} check(s) failed" if failed else "all checks passed")
    return 1 if failed else 0
