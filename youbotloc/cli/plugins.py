"""``youbotloc plugins``: what plugins exist here (devices, networks, feature kinds) and why any
is unavailable."""

from __future__ import annotations

import argparse

from youbotloc import registry


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plugins", help="list plugins (devices, networks, feature kinds) and "
                                       "their availability",
                       description="List every plugin (built-in and entry-point) by kind, "
                                   "with why an unavailable one is unavailable: the devices "
                                   "(base, arm, camera, sink), the networks train.architecture "
                                   "names (network) and the local-feature kinds map.features "
                                   "names (features).")
    p.add_argument("--kind", choices=registry.KINDS, help="only this kind")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    kinds = [args.kind] if args.kind else list(registry.KINDS)
    for kind in kinds:
        infos = registry.available(kind)
        if not infos:
            continue
        print(f"{kind}:")
        for info in infos:
            state = "ok" if info.available else "unavailable"
            line = f"  {info.name:<18} {state:<12} {info.target}"
            if info.origin != "builtin":
                line += f"  [{info.origin}]"
            print(line)
            if not info.available:
                print(f"  {'':<18} {'':<12} why: {info.reason}")
    return 0
