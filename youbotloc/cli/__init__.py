"""The ``youbotloc`` command.

Each subcommand lives in its own module under :mod:`youbotloc.cli` with a
``register(subparsers)`` function that adds its parser and sets ``func(args) -> int``. A command's
settings come from its config sections: :func:`youbotloc.cli.common.config_from_args` reads the
file and applies ``--set`` and the flags derived from the sections
(:mod:`youbotloc.config.flags`).
User errors (:class:`~youbotloc.errors.YoubotlocError`) print one line to stderr and exit 2;
``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from typing import NoReturn

from youbotloc import __version__
from youbotloc.config.flags import add_set_flag
from youbotloc.errors import YoubotlocError
from youbotloc.signals import Terminated, terminate_as_interrupt

#: subcommand -> module (imported when the parser is built; modules import heavy things lazily)
COMMANDS = {
    "demo": "youbotloc.cli.demo",
    "sim": "youbotloc.cli.sim",
    "plugins": "youbotloc.cli.plugins",
    "doctor": "youbotloc.cli.doctor",
    "arm-pose": "youbotloc.cli.arm_pose",
    "timesync": "youbotloc.cli.timesync",
    "shim": "youbotloc.cli.shim",
    "record": "youbotloc.cli.record",
    "bag": "youbotloc.cli.bag",
    "dataset": "youbotloc.cli.dataset",
    "train": "youbotloc.cli.train",
    "evaluate": "youbotloc.cli.evaluate",
    "map": "youbotloc.cli.map",
    "export": "youbotloc.cli.export",
    "run": "youbotloc.cli.run",
    "config": "youbotloc.cli.config",
}

EXIT_USER_ERROR = 2
#: the exit status after SIGTERM (128 + 15, as a shell reports a process killed by it)
EXIT_TERMINATED = 143


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line, like every other user error (``--help``
    shows the usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} "
                                   f"(see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="youbotloc",
        description="Vision-based localization of a KUKA youBot: drivers, recording, "
                    "datasets, training and the live runtime.",
    )
    parser.add_argument("--version", action="version", version=f"youbotloc {__version__}")
    parser.add_argument("-c", "--config", metavar="FILE",
                        help="robot set-up YAML (default: the embedded simulated youBot)")
    parser.add_argument("--debug", action="store_true",
                        help="debug logging and full tracebacks")
    add_set_flag(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMANDS.values():
        importlib.import_module(module_name).register(sub)
    return parser


def _setup_logging(debug: bool) -> None:
    level = logging.DEBUG if debug else logging.INFO
    fmt = "%(levelname)s %(name)s: %(message)s" if debug else "%(message)s"
    logging.basicConfig(level=level, format=fmt, stream=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``youbotloc`` command; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # a usage error (printed on one line) returns like the others
        if stop.code == EXIT_USER_ERROR:
            return EXIT_USER_ERROR
        raise
    _setup_logging(args.debug)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return EXIT_USER_ERROR
    try:
        with terminate_as_interrupt():
            return int(args.func(args) or 0)
    except YoubotlocError as err:
        if args.debug:
            raise
        print(f"youbotloc {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Terminated:
        print(f"youbotloc {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"youbotloc {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and closed early
        sys.stderr.close()
        return 0
    except OSError as err:
        # the environment refused: a read-only or full disk, a missing or unwritable path
        if args.debug:
            raise
        where = f"{err.filename}: " if err.filename else ""
        what = err.strerror or str(err) or type(err).__name__
        print(f"youbotloc {args.command}: error: {where}{what}", file=sys.stderr)
        return EXIT_USER_ERROR


def run() -> None:
    """Console-script wrapper."""
    sys.exit(main())
