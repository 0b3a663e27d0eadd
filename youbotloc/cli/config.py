"""``youbotloc config show``: the effective settings and where each came from."""

from __future__ import annotations

import argparse
import json

from youbotloc.cli.common import config_from_args
from youbotloc.config.flags import origins
from youbotloc.config.parse import to_plain
from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show the effective settings",
                       description="Settings come from their defaults, then the config file "
                                   "(-c), then --set KEY=VALUE and a command's own flags.")
    csub = p.add_subparsers(dest="config_command", metavar="COMMAND", required=True)
    s = csub.add_parser("show", help="print every setting with its origin (default, "
                                     "FILE:LINE or the flag)",
                        description="Print the effective settings of -c FILE (or the embedded "
                                    "default) with --set applied, one per line with where it "
                                    "came from: e.g. youbotloc -c robot.yaml --set "
                                    "localizer.min_inliers=30 config show localizer")
    s.add_argument("section", nargs="?", help="a section or key path (e.g. map, "
                                              "runtime.localizer); default: everything")
    s.add_argument("--json", action="store_true", help="as JSON: key -> {value, origin}")
    s.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    import dataclasses


    cfg = config_from_args(args)
    path: tuple[str, ...] = tuple(args.section.split(".")) if args.section else ()
    obj = cfg
    for p in path:
        if not dataclasses.is_dataclass(obj) or not hasattr(obj, p) or p in (
                "source", "flag_origins"):
            known = ", ".join(f.name for f in dataclasses.fields(obj)  # type: ignore[arg-type]
                              if not f.metadata.get("internal")) \
                if dataclasses.is_dataclass(obj) else ""
            raise UsageError(f"no section {args.section!r}" + (f" (known: {known})"
                                                             if known else ""))
        obj = getattr(obj, p)
    rows = origins(cfg, path)
    if args.json:
        print(json.dumps({k: {"value": to_plain(v), "origin": o} for k, v, o in rows},
                         indent=1))
        return 0
    width = max((len(k) for k, _v, _o in rows), default=0)
    for k, v, o in rows:
        print(f"{k:<{width}} = {json.dumps(to_plain(v))}  # {o}")
    return 0
