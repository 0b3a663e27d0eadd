"""``youbotloc arm-pose``: list, show, go to and save named arm poses.

Examples::

    youbotloc arm-pose list
    youbotloc -c robot.yaml arm-pose show
    youbotloc -c robot.yaml arm-pose go viewing --dry-run
    youbotloc -c robot.yaml arm-pose go viewing --speed 0.2
    youbotloc -c robot.yaml arm-pose save viewing --force
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from youbotloc import registry
from youbotloc.cli.common import config_from_args, number
from youbotloc.errors import UsageError
from youbotloc.registry import DeviceContext


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "arm-pose", help="move the arm to a named pose safely, show or save poses",
        description="Named arm poses (the camera's viewpoint). 'go' checks the target against "
                    "the joint limits and margin before sending anything, moves all joints in "
                    "one speed-limited trajectory, and verifies the result; Ctrl-C stops it.")
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    lp = acts.add_parser("list", help="the named poses in the config")
    lp.add_argument("--json", action="store_true", help="print JSON")
    sp = acts.add_parser("show", help="joint angles now, distance to each pose, camera pose")
    sp.add_argument("--json", action="store_true", help="print JSON")
    gp = acts.add_parser("go", help="move to a named pose")
    gp.add_argument("name", help="pose name (see 'arm-pose list')")
    gp.add_argument("-y", "--yes", action="store_true", help="do not ask for confirmation")
    gp.add_argument("--dry-run", action="store_true", help="print the plan, send nothing")
    gp.add_argument("--timeout", type=number(float, gt=0, max=600), metavar="S",
                    help="seconds to reach the pose (default arm_safety.move_timeout_s)")
    gp.add_argument("--speed", type=number(float, gt=0), metavar="RAD_S",
                    help="joint speed limit, at most arm_safety.max_speed_rad_s")
    vp = acts.add_parser("save", help="store the current joint angles as a named pose")
    vp.add_argument("name", help="pose name")
    vp.add_argument("--force", action="store_true", help="replace an existing pose")
    p.set_defaults(func=run, _parser=p)


def _confirm(question: str) -> bool:
    if not sys.stdin.isatty():
        raise UsageError("refusing to move the arm without confirmation: stdin is not a "
                         "terminal; pass --yes")
    try:
        answer = input(question)
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2))


def run(args: argparse.Namespace) -> int:
    from youbotloc.arm_pose import command

    action = getattr(args, "action", None)
    if action is None:
        args._parser.print_help(sys.stderr)
        return 2
    cfg = config_from_args(args)
    if action == "list":
        rows = command.list_poses(cfg)
        if args.json:
            _print_json([r.to_dict() for r in rows])
        else:
            print(command.format_list(rows))
        return 0

    ctx = DeviceContext.for_config(cfg)
    arm = registry.create("arm", cfg.arm, ctx)
    with arm:
        if action == "show":
            report = command.show(arm, cfg)
            if args.json:
                _print_json(report.to_dict())
            else:
                print(command.format_show(report))
            return 0
        if action == "go":
            try:
                command.go(arm, cfg, ctx.clock, args.name, sys.stdout, yes=args.yes,
                           dry_run=args.dry_run, timeout_s=args.timeout,
                           speed_rad_s=args.speed, confirm=_confirm)
            except KeyboardInterrupt:
                print("interrupted: the arm was told to stop", file=sys.stderr)
                raise
            return 0
        if action == "save":
            command.save(arm, cfg, args.name, sys.stdout, force=args.force)
            return 0
    raise UsageError(f"unknown arm-pose action {action!r}")
