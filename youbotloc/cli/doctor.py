"""``youbotloc doctor``: check a set-up and say what is wrong and how to fix it.

Each area of the package contributes a ``doctor_checks(config) -> list[Check]`` function;
they are listed in :data:`PROVIDERS` and run in order. Checks that belong to one plugin live
on the plugin class, as its :meth:`~youbotloc.interfaces.Device.doctor_checks` hook: the
doctor loads the class configured for base, arm, camera and each sink through the registry
(built-ins and entry points alike) and calls the hook, so a third-party plugin's checks run the
same way and no check here tests a plugin's name.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable, Iterable

from youbotloc import registry
from youbotloc.cli.common import config_from_args
from youbotloc.config import Config, PluginSpec
from youbotloc.doctor import Check

PROVIDERS = [
    "youbotloc.cli.doctor:config_checks",
    "youbotloc.cli.doctor:device_checks",
    "youbotloc.drivers.camera.doctor:doctor_checks",
    "youbotloc.timesync.doctor:doctor_checks",
    "youbotloc.record.doctor:doctor_checks",
    "youbotloc.arm_pose.doctor:doctor_checks",
    "youbotloc.infer.doctor:runtime_checks",
    "youbotloc.cli.doctor:sink_hook_checks",
    "youbotloc.infer.doctor:service_checks",
]

INSTALL_FIX = "install the extra named above or choose another plugin"


def _devices(cfg: Config) -> list[tuple[str, PluginSpec]]:
    return [("base", cfg.base), ("arm", cfg.arm), ("camera", cfg.camera)]


def config_checks(cfg: Config) -> list[Check]:
    """Each configured base, arm and camera plugin loads and has what it needs installed."""
    out = []
    for kind, spec in _devices(cfg):
        try:
            reason = registry.load_device(kind, spec.plugin).check_available()
        except Exception as err:  # doctor reports, never crashes
            out.append(Check(f"{kind} plugin {spec.plugin}", "fail", str(err), INSTALL_FIX))
            continue
        if reason:
            out.append(Check(f"{kind} plugin {spec.plugin}", "fail", reason, INSTALL_FIX))
        else:
            out.append(Check(f"{kind} plugin {spec.plugin}", "ok"))
    return out


def plugin_checks(registry_kind: str, section: str, spec: PluginSpec,
                  cfg: Config) -> list[Check]:
    """The plugin's own checks: its class's ``doctor_checks(section, spec, cfg)`` hook.

    A plugin that does not load gives nothing here: :func:`config_checks` (and the runtime's
    sink checks) already report it with the extra to install. A hook that raises is reported
    as a failed check, so it cannot hide the others.
    """
    try:
        cls = registry.load_device(registry_kind, spec.plugin)
    except Exception:  # reported by the load checks
        return []
    try:
        return list(cls.doctor_checks(section, spec, cfg))
    except Exception as err:  # a broken hook must not hide the other checks
        return [Check(f"{section} plugin {spec.plugin}", "fail",
                      f"the plugin's doctor check itself failed: {err}")]


def device_checks(cfg: Config) -> list[Check]:
    """The base, arm and camera plugins' own checks (links, ports, the simulated world)."""
    return [c for kind, spec in _devices(cfg) for c in plugin_checks(kind, kind, spec, cfg)]


def sink_hook_checks(cfg: Config) -> list[Check]:
    """Each sink plugin's own checks, for the section ``sinks[i]``."""
    return [c for i, spec in enumerate(cfg.sinks)
            for c in plugin_checks("sink", f"sinks[{i}]", spec, cfg)]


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
            checks = [Check(provider.__module__, "fail",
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
