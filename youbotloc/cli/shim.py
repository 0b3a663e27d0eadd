"""``youbotloc shim``: placeholder until its issue lands."""

from __future__ import annotations

import argparse

from youbotloc.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("shim", help="(not built yet)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise UsageError("'shim' is not built yet")
