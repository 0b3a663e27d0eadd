"""``youbotloc run``: the live pose runtime (camera -> model -> pose sinks)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import threading
from pathlib import Path
from typing import Any

from youbotloc.cli.common import config_from_args, number
from youbotloc.config import Config, PluginSpec
from youbotloc.config.flags import add_section_flags, apply_values
from youbotloc.config.parse import KeyPath
from youbotloc.config.runtime import (
    FusionConfig,
    LocalizerRuntimeConfig,
    PoseGuardConfig,
    RuntimeConfig,
    ViewerConfig,
)
from youbotloc.errors import UsageError
from youbotloc.files import atomic_path, check_output
from youbotloc.registry import DeviceContext
from youbotloc.signals import stop_on_signals
from youbotloc.types import parse_hostport

log = logging.getLogger(__name__)


def _udp(text: str) -> PluginSpec:
    try:
        host, port = parse_hostport(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}: {err}") from None
    return PluginSpec("udp", {"host": host, "port": port})


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run the live pose runtime (camera -> model -> ROS 2 / JSON / UDP)",
        description="Load the trained model, check it against the camera and the arm pose, and "
                    "publish a pose for every newest frame (optionally fused with wheel "
                    "odometry) to the configured sinks, until --seconds pass or SIGTERM/Ctrl-C. "
                    "Under systemd (Type=notify) it reports READY, STATUS and WATCHDOG.")
    p.add_argument("--seconds", type=number(float, gt=0, max=1e9),
                   help="stop after this long (default: run until stopped)")
    p.add_argument("--map", type=Path, metavar="MAP",
                   help="geometric localization against this map (youbotloc map build); turns "
                        "runtime.localizer on")
    p.add_argument("--localizer", action=argparse.BooleanOptionalAction, default=None,
                   help="run the geometric map localizer (default runtime.localizer.enabled)")
    # run's values are refused when the command line is parsed (check_at_parse), as its
    # numeric flags always were
    add_section_flags(p, RuntimeConfig, ("runtime",), check_at_parse=True)
    add_section_flags(p, FusionConfig, ("runtime", "fusion"), prefix="fusion-",
                      renamed={"enabled": "--fusion"}, check_at_parse=True)
    add_section_flags(p, PoseGuardConfig, ("runtime", "pose_guard"), prefix="pose-guard-",
                      renamed={"mode": "--pose-guard"}, check_at_parse=True)
    add_section_flags(p, LocalizerRuntimeConfig, ("runtime", "localizer"),
                      skip=("enabled", "map"), prefix="localizer-", check_at_parse=True)
    add_section_flags(p, ViewerConfig, ("runtime", "viewer"), prefix="viewer-",
                      renamed={"address": "--viewer"}, check_at_parse=True,
                      title="Foxglove views (docs/views.md; need the viewer extra)")
    p.add_argument("--mcap", metavar="FILE", type=Path,
                   help="record the views' topics to this MCAP file (written atomically; an "
                        "existing file is refused)")
    out = p.add_argument_group("sinks (any of these replace the configured sinks)")
    out.add_argument("--jsonl", metavar="PATH",
                     help="JSON lines to PATH ('-': stdout); an existing file is refused "
                          "unless --append")
    out.add_argument("--append", action="store_true",
                     help="with --jsonl: add to an existing file instead of refusing it")
    out.add_argument("--udp", metavar="HOST:PORT", type=_udp, action="append",
                     help="JSON datagrams to HOST:PORT (repeatable)")
    out.add_argument("--ros2", action="store_true", help="ROS 2 topic and TF (needs rclpy)")
    out.add_argument("--no-sinks", action="store_true", help="publish nothing (benchmarks)")
    p.add_argument("--summary", metavar="PATH", type=Path,
                   help="write the run summary (poses, drops, fps, latency) as JSON")
    p.set_defaults(func=run)


def _apply(args: argparse.Namespace) -> Config:
    """The config with the command line applied: the derived flags, then ``--map`` and
    ``--localizer`` (the map's pin follows the file), then the sink options."""
    cfg = config_from_args(args)
    if args.map is not None or args.localizer is not None:
        cfg = apply_values(cfg, _localizer_flags(cfg, args))
        lc = cfg.runtime.localizer
        if lc.enabled and lc.map is None:
            raise UsageError("--localizer needs a map: --map MAP or runtime.localizer.map")
    sinks: list[PluginSpec] = []
    if args.jsonl:
        sinks.append(PluginSpec("jsonl", {"path": args.jsonl, "append": bool(args.append)}))
    sinks += args.udp or []
    if args.ros2:
        sinks.append(PluginSpec("ros2", {}))
    if args.no_sinks and sinks:
        raise UsageError("--no-sinks cannot be combined with --jsonl/--udp/--ros2")
    if sinks or args.no_sinks:
        cfg = dataclasses.replace(cfg, sinks=sinks)
    return cfg


def _localizer_flags(cfg: Config, args: argparse.Namespace) -> list[tuple[KeyPath, Any, str]]:
    key = ("runtime", "localizer")
    lc = cfg.runtime.localizer
    given: list[tuple[KeyPath, Any, str]] = []
    if args.map is not None:
        if args.localizer is False:
            raise UsageError("--map cannot be combined with --no-localizer")
        given += [((*key, "map"), str(args.map), "--map"), ((*key, "enabled"), True, "--map")]
        # the pin follows the file, however its path is spelt (unless a flag set it)
        same = lc.map is not None and Path(lc.map).resolve() == Path(args.map).resolve()
        pinned = (*key, "map_sha256") in dict(cfg.flag_origins)
        if not same and not pinned:
            given.append(((*key, "map_sha256"), None, "--map"))
    if args.localizer is not None:
        given.append(((*key, "enabled"), args.localizer,
                      "--localizer" if args.localizer else "--no-localizer"))
    return given


def _views(cfg: Config, mcap: Path | None) -> contextlib.AbstractContextManager[Any]:
    """The Foxglove views asked for (``--viewer`` / ``runtime.viewer.address``, ``--mcap``),
    checked before any work: the SDK installed, the file new and writable, the port free."""
    vc = cfg.runtime.viewer
    if vc.address is None and mcap is None:
        return contextlib.nullcontext()
    from youbotloc.views.topics import check_new_recording, require_sdk
    if mcap is not None:
        check_new_recording(mcap, "the MCAP recording")
    else:
        require_sdk()
    from youbotloc.views.writer import Views
    return Views(vc, serve=vc.host_port() if vc.address is not None else None, mcap=mcap)


def run(args: argparse.Namespace) -> int:
    from youbotloc.infer.runtime import run_live
    cfg = _apply(args)
    if args.summary is not None:  # before the run, not after it
        check_output(args.summary, what="the run summary")
    events = cfg.runtime.events
    if events is not None and events.exists() and not events.is_file():
        raise UsageError(f"{events}: not a regular file: the events are appended to a file")
    if events is not None and not events.exists():  # an existing file is appended to
        check_output(events, what="the events file")
    ctx = DeviceContext.for_config(cfg)
    stop = threading.Event()
    with stop_on_signals(stop), _views(cfg, args.mcap) as views:
        summary = run_live(cfg, ctx, cfg.runtime.model, seconds=args.seconds,
                           stop_event=stop, views=views)
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(args.summary) as tmp:
            tmp.write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
    return 0
