"""Command-line flags derived from config dataclasses, so a setting has one home.

A command adds the flags of a config section with :func:`add_section_flags`: one
``--field-name`` per field, whose help is the field's line in the class docstring and whose
default is the dataclass's. A flag given on the command line overrides the YAML file, which
overrides the default; :func:`apply_flags` checks the value with the same rules as the YAML
parser (type, range, finiteness) and names the flag in its one-line error. ``--set KEY=VALUE``
(any key path, e.g. ``--set localizer.min_inliers=30``) reaches every setting the same way.
:func:`origins` says where each effective value came from, for ``youbotloc config show``.

>>> from youbotloc.config import LocalizerConfig, default_config
>>> p = argparse.ArgumentParser()
>>> add_section_flags(p, LocalizerConfig, ("localizer",), only=("min_inliers",))
>>> cfg = apply_flags(default_config(), p.parse_args(["--min-inliers", "30"]))
>>> cfg.localizer.min_inliers
30
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import logging
import re
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

import yaml

from youbotloc.config.parse import KeyPath, Source, convert, format_path
from youbotloc.errors import ConfigError

log = logging.getLogger(__name__)

T = TypeVar("T")

#: the parser default that lists the flags a command derived from config sections
_SPECS = "_config_flags"


@dataclass(frozen=True)
class FlagSpec:
    """One derived flag: the key path of its setting and the option string."""

    path: KeyPath          # e.g. ("localizer", "min_inliers")
    flag: str              # e.g. "--min-inliers"
    dest: str              # the argparse destination
    deprecated_as: str | None = None  # the flag's new spelling, when this one is an old one


def _field_help(cls: type) -> dict[str, str]:
    """``name -> text`` from the ``Attributes:`` section of a Google-style class docstring
    (``a, b: text`` documents both)."""
    doc = inspect.getdoc(cls) or ""
    out: dict[str, str] = {}
    if "Attributes:" not in doc:
        return out
    body = doc.split("Attributes:", 1)[1].splitlines()
    names: list[str] = []
    for line in body:
        m = re.match(r"^    (\w+(?:,\s*\w+)*):\s*(.*)$", line)
        if m:
            names = [n.strip() for n in m.group(1).split(",")]
            for n in names:
                out[n] = m.group(2)
        elif line.startswith("        ") and names:
            for n in names:
                out[n] += " " + line.strip()
        elif line.strip() and not line.startswith(" "):
            break
    return out


def _metavar(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        words = [a for a in args if typing.get_origin(a) is Literal]
        if words:  # e.g. PoseGuardConfig.mode: a choice or a YAML boolean
            return "{" + ",".join(str(c) for c in typing.get_args(words[0])) + "}"
        if args == [bool]:
            return "{true,false,none}"
        return _metavar(args[0]) if len(args) == 1 else "VALUE"
    if origin is dict:
        return "JSON"
    if origin in (tuple, list):
        return "A,B"
    return {int: "N", float: "X", str: "TEXT", Path: "PATH"}.get(tp, "VALUE")


def _choices(tp: Any) -> tuple[Any, ...] | None:
    if typing.get_origin(tp) is Literal:
        return typing.get_args(tp)
    return None


def _flag_name(name: str, prefix: str, renamed: Mapping[str, str]) -> str:
    given = renamed.get(name)
    if given is not None and given.startswith("--"):
        return given
    return "--" + prefix + (given or name.replace("_", "-"))


def field_type(cls: type, name: str, flag: str = "") -> Any:
    """An argparse ``type=`` that checks a command-line value of the field ``name`` of the
    config dataclass ``cls`` by the YAML parser's rules (type, range, finiteness): for a flag
    whose bad value is to be refused when the command line is parsed."""
    tp, meta = _field(cls, name)

    def check(text: str) -> str:
        try:
            convert(tp, _raw_value(tp, text), (), Source(name=flag or "-"), meta)
        except ConfigError as err:
            raise argparse.ArgumentTypeError(
                str(err).split(": ", 1)[-1]) from None
        return text  # applied (and converted) by apply_flags, with its origin
    check.__name__ = getattr(tp, "__name__", "value")
    return check


def add_section_flags(parser: argparse.ArgumentParser, cls: type, section: KeyPath, *,
                      only: Iterable[str] | None = None, skip: Iterable[str] = (),
                      prefix: str = "", renamed: Mapping[str, str] | None = None,
                      deprecated: Mapping[str, str] | None = None,
                      title: str | None = None, check_at_parse: bool = False) -> None:
    """Add a flag per field of the config dataclass ``cls`` found at ``section`` of the
    :class:`~youbotloc.config.Config` (nested dataclass fields are left out: give them their
    own call).

    Args:
        only: just these fields (in this order); ``skip``: all but these.
        prefix: put before every flag name (``calib-`` gives ``--calib-margin``).
        renamed: ``field -> flag name`` where the derived name is not the one to use (with
            the prefix; a name given with its ``--`` is taken as it is).
        deprecated: ``old flag name -> field``: old spellings that still work, with a one-line
            deprecation warning.
        title: an argument group's title (default: the section's key path).
        check_at_parse: refuse a value outside the field's type or range when the command line
            is parsed (argparse's usage error), not when it is applied; the checks across
            fields run when it is applied either way.
    """
    hints = typing.get_type_hints(cls)
    helps = _field_help(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init
              and not f.metadata.get("internal")}
    names = list(only) if only is not None else [n for n in fields if n not in set(skip)]
    group = parser.add_argument_group(title or f"{format_path(section)} settings "
                                      "(flags override the config file)")
    specs: list[FlagSpec] = list(parser.get_default(_SPECS) or [])
    renamed = dict(renamed or {})
    for name in names:
        f = fields[name]
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            continue
        flag = _flag_name(name, prefix, renamed)
        dest = "_cfg_" + "_".join(str(p) for p in (*section, name))
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        text = helps.get(name, "")
        shown = "none" if default is None else (
            ",".join(str(v) for v in default) if isinstance(default, tuple) else default)
        help_text = f"{text} (default {shown}; {format_path((*section, name))})".strip()
        help_text = help_text.replace("%", "%%")
        if tp is bool:
            group.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=help_text)
        else:
            choices = _choices(tp)
            checked: dict[str, Any] = {"type": field_type(cls, name, flag)} if \
                check_at_parse else {}
            group.add_argument(flag, dest=dest, default=argparse.SUPPRESS,
                               metavar=None if choices else _metavar(tp),
                               choices=[str(c) for c in choices] if choices else None,
                               help=help_text, **checked)
        specs.append(FlagSpec((*section, name), flag, dest))
    for old, name in (deprecated or {}).items():
        new = _flag_name(name, prefix, renamed)
        dest = "_cfgold_" + old.replace("-", "_")
        tp = hints[name]
        group.add_argument("--" + old, dest=dest, default=argparse.SUPPRESS,
                           metavar=_metavar(tp), help=argparse.SUPPRESS)
        specs.append(FlagSpec((*section, name), "--" + old, dest, deprecated_as=new))
    parser.set_defaults(**{_SPECS: specs})


def add_set_flag(parser: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable): any setting by its key path."""
    parser.add_argument("--set", dest="_cfg_set", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override one setting of the config file by its key path, e.g. "
                             "--set localizer.min_inliers=30 (repeatable; after -c, before "
                             "the command's own flags)")


def _raw_value(tp: Any, raw: Any) -> Any:
    """The YAML value a command-line string stands for, for type ``tp``."""
    if not isinstance(raw, str):
        return raw  # BooleanOptionalAction gives a bool
    base = tp
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if raw.strip().lower() in ("none", "null", "~"):
            return None
        base = args[0] if len(args) == 1 else tp
    if base is str or typing.get_origin(base) is Literal and all(
            isinstance(a, str) for a in typing.get_args(base)):
        return raw
    if base is float:
        try:
            return float(raw)  # "nan" and "inf" too: refused as non-finite, by name
        except ValueError:
            return raw
    if typing.get_origin(base) in (tuple, list) and not raw.strip().startswith("["):
        raw = "[" + ",".join(p for p in re.split(r"[,\s]+", raw.strip()) if p) + "]"
    if typing.get_origin(base) is dict or base is dict:
        try:  # JSON first: YAML 1.1 reads a number like 1e9 as a string
            return json.loads(raw)
        except json.JSONDecodeError:
            pass
    try:
        return yaml.safe_load(raw)
    except yaml.YAMLError:
        return raw


def _field(cls: type, name: str) -> tuple[Any, Mapping[str, Any]]:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name == name:
            return hints[name], f.metadata
    raise KeyError(name)


def _get(obj: Any, path: Sequence[str | int]) -> Any:
    for p in path:
        obj = getattr(obj, str(p))
    return obj


def _replace_at(obj: Any, path: Sequence[str | int], updates: dict[str, Any], where: str) -> Any:
    """``obj`` with ``updates`` applied to the dataclass at ``path`` (rebuilt upwards)."""
    if not path:
        try:
            return dataclasses.replace(obj, **updates)
        except (ValueError, TypeError) as err:
            raise ConfigError(f"{where}: {err}") from err
    head = str(path[0])
    return dataclasses.replace(obj, **{head: _replace_at(getattr(obj, head), path[1:],
                                                         updates, where)})


def _parse_set(item: str) -> tuple[KeyPath, str]:
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. localizer.min_inliers=30")
    return tuple(p for p in key.strip().split(".")), value


def apply_flags(cfg: T, args: argparse.Namespace) -> T:
    """``cfg`` (from the config file or the default) with the ``--set`` items and the derived
    flags given in ``args`` applied, in that order. Bad values raise a :class:`ConfigError`
    naming the flag; old flag spellings warn once."""
    given: list[tuple[KeyPath, Any, str]] = []
    for item in getattr(args, "_cfg_set", None) or []:
        path, value = _parse_set(item)
        given.append((path, value, f"--set {format_path(path)}"))
    specs: list[FlagSpec] = getattr(args, _SPECS, None) or []
    current = {s.path for s in specs if s.deprecated_as is None and s.dest in vars(args)}
    for spec in specs:
        if spec.dest not in vars(args):
            continue
        if spec.deprecated_as is not None:
            log.warning("%s is deprecated: use %s", spec.flag, spec.deprecated_as)
            if spec.path in current:
                continue  # the new spelling wins
        given.append((spec.path, getattr(args, spec.dest), spec.flag))
    return apply_values(cfg, given)


def apply_values(cfg: T, given: Iterable[tuple[KeyPath, Any, str]]) -> T:
    """``cfg`` with each ``(key path, value, origin)`` set in turn: a string is read as on the
    command line, any value checked by the YAML parser's rules, and the origin (a flag) is
    what ``config show`` says set it. For a command-line option that sets settings in a way
    a derived flag cannot (``train --input-size WxH`` sets two, ``demo --quick`` a preset)."""
    overrides: list[tuple[KeyPath, str]] = []
    for path, raw, flag in given:
        *section, name = path
        try:
            holder = _get(cfg, section)
            if not dataclasses.is_dataclass(holder):
                raise KeyError(name)
            tp, meta = _field(type(holder), str(name))
        except (AttributeError, KeyError):
            raise ConfigError(f"{flag}: no such setting {format_path(path)!r}") from None
        if dataclasses.is_dataclass(tp):
            raise ConfigError(f"{flag}: {format_path(path)} is a section; set one of its keys")
        value = convert(tp, _raw_value(tp, raw), (), Source(name=flag), meta)
        cfg = _replace_at(cfg, section, {str(name): value}, flag)
        overrides.append((tuple(path), flag))
    if overrides and hasattr(cfg, "flag_origins"):
        cfg = dataclasses.replace(cfg, flag_origins=(*cfg.flag_origins,
                                                     *overrides))  # type: ignore[type-var]
    return cfg


def origins(cfg: Any, path: KeyPath = ()) -> list[tuple[str, Any, str]]:
    """``(key path, value, origin)`` of every setting under ``path`` of a
    :class:`~youbotloc.config.Config`: ``default``, ``FILE:LINE`` or the flag that set it."""
    flags = dict(getattr(cfg, "flag_origins", ()) or ())
    src: Source = cfg.source
    out: list[tuple[str, Any, str]] = []

    def walk(obj: Any, p: KeyPath) -> None:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                if f.metadata.get("internal"):
                    continue
                walk(getattr(obj, f.name), (*p, f.name))
            return
        if p in flags:
            where = flags[p]
        elif p in src.lines:
            where = src.where(p)
        else:
            where = next((src.where(p[:i]) for i in range(len(p) - 1, 0, -1)
                          if p[:i] in src.lines and p[:i] != ()), "default")
            if where != "default" and not isinstance(obj, (dict, list)):
                where = "default"
        out.append((format_path(p), obj, where))

    walk(_get(cfg, path), path)
    return out
