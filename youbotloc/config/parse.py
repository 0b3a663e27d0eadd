"""YAML to typed, frozen dataclasses, with errors that name the file, line and key path.

Any frozen dataclass can be a schema. Supported field types: ``int``, ``float`` (ints accepted),
``str``, ``bool``, ``pathlib.Path``, ``Literal[...]``, ``X | None``, ``tuple[X, ...]``,
``tuple[X, Y]``, ``list[X]``, ``dict[str, X]``, nested dataclasses and ``Any`` (kept raw).
Range checks come from field metadata: ``field(default=1.0, metadata={"min": 0, "max": 10})``;
``"min_len"`` / ``"max_len"`` for sequences and strings; ``"gt"`` for a strict lower bound;
``"whole": True`` lets an ``int`` field take a float without a fraction (JSON may write 64.0).

>>> src = Source.from_text("rate_hz: -3\\n", "robot.yaml")
>>> parse(MyConfig, src.data, src)  # doctest: +SKIP
ConfigError: robot.yaml:1: rate_hz: must be >= 1, got -3
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

import yaml

from youbotloc.errors import ConfigError
from youbotloc.files import read_text

T = TypeVar("T")
KeyPath = tuple[str | int, ...]


@dataclasses.dataclass(frozen=True)
class Source:
    """Where a mapping came from: a file name and the line of every key path in it."""

    name: str
    lines: Mapping[KeyPath, int] = dataclasses.field(default_factory=dict)
    data: Any = None

    @classmethod
    def from_text(cls, text: str, name: str) -> Source:
        """Parse YAML text, remembering the line of each key path."""
        try:
            loader = yaml.SafeLoader(text)
            try:
                node = loader.get_single_node()
                lines: dict[KeyPath, int] = {}
                data = _to_python(loader, node, (), lines, name) if node is not None else None
            finally:
                loader.dispose()
        except yaml.MarkedYAMLError as err:
            mark = err.problem_mark or err.context_mark
            where = f"{name}:{mark.line + 1}" if mark else name
            raise ConfigError(f"{where}: not valid YAML: {err.problem or err}") from err
        except yaml.YAMLError as err:
            raise ConfigError(f"{name}: not valid YAML: {err}") from err
        return cls(name=name, lines=lines, data=data)

    @classmethod
    def from_file(cls, path: str | Path) -> Source:
        """Read and parse a YAML file; a missing or unreadable file is a :class:`ConfigError`."""
        p = Path(path)
        try:  # a regular file of bounded size: a FIFO named with -c must not hang the start
            text = read_text(p, what="config file", max_bytes=1 << 24, error=ConfigError)
        except FileNotFoundError as err:
            raise ConfigError(f"{p}: config file not found") from err
        return cls.from_text(text, str(p))

    def where(self, path: KeyPath) -> str:
        """``file:line`` for a key path (the nearest enclosing key with a known line)."""
        p = tuple(path)
        while p:
            if p in self.lines:
                return f"{self.name}:{self.lines[p]}"
            p = p[:-1]
        return self.name

    def error(self, path: KeyPath, problem: str) -> ConfigError:
        """A :class:`ConfigError` naming file, line, key path and the problem."""
        key = format_path(path)
        prefix = f"{self.where(path)}: {key}: " if key else f"{self.where(path)}: "
        return ConfigError(prefix + problem)


def format_path(path: KeyPath) -> str:
    """``("arm", "params", "limits", 2)`` -> ``arm.params.limits[2]``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _to_python(loader: yaml.SafeLoader, node: yaml.Node, path: KeyPath,
               lines: dict[KeyPath, int], name: str) -> Any:
    lines.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            if not isinstance(key, (str, int)):
                raise ConfigError(f"{name}:{key_node.start_mark.line + 1}: "
                                  f"{format_path(path)}: keys must be strings")
            key = str(key)
            if key in out:
                raise ConfigError(f"{name}:{key_node.start_mark.line + 1}: duplicate key "
                                  f"{format_path(path + (key,))!r}")
            lines[path + (key,)] = key_node.start_mark.line + 1
            out[key] = _to_python(loader, value_node, path + (key,), lines, name)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_to_python(loader, item, path + (i,), lines, name)
                for i, item in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} values"
        return f"a list of {_type_name(args[0]) if args else 'values'}"
    if origin is dict or tp is dict:
        return "a mapping"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false",
            Path: "a path"}.get(tp, getattr(tp, "__name__", str(tp)))


def _check_range(value: Any, meta: Mapping[str, Any], path: KeyPath, src: Source) -> None:
    if "min" in meta and value < meta["min"]:
        raise src.error(path, f"must be >= {meta['min']}, got {value!r}")
    if "gt" in meta and value <= meta["gt"]:
        raise src.error(path, f"must be > {meta['gt']}, got {value!r}")
    if "max" in meta and value > meta["max"]:
        raise src.error(path, f"must be <= {meta['max']}, got {value!r}")


def _check_len(value: Any, meta: Mapping[str, Any], path: KeyPath, src: Source) -> None:
    if "min_len" in meta and len(value) < meta["min_len"]:
        raise src.error(path, f"needs at least {meta['min_len']} entries, got {len(value)}")
    if "max_len" in meta and len(value) > meta["max_len"]:
        raise src.error(path, f"takes at most {meta['max_len']} entries, got {len(value)}")


def convert(tp: Any, value: Any, path: KeyPath, src: Source,
            meta: Mapping[str, Any] | None = None) -> Any:
    """Convert a raw YAML value to ``tp``, raising a :class:`ConfigError` on mismatch."""
    meta = meta or {}
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return convert(arg, value, path, src, meta)
            except ConfigError as err:
                errors.append(err)
        if len(errors) == 1:
            raise errors[0]
        raise src.error(path, f"expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        allowed = typing.get_args(tp)
        bool_ok = isinstance(value, bool) == any(isinstance(a, bool) for a in allowed)
        if value not in allowed or not bool_ok:
            raise src.error(path, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return parse(tp, value, src, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise src.error(path, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if meta.get("whole") and isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise src.error(path, f"expected an integer, got {value!r}")
        _check_range(value, meta, path, src)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise src.error(path, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise src.error(path, f"expected a finite number, got {value!r}")
        _check_range(float(value), meta, path, src)
        return float(value)
    if tp is str or tp is Path:
        if not isinstance(value, str):
            raise src.error(path, f"expected {_type_name(tp)}, got {value!r}")
        if tp is str and not value and meta.get("min_len", 0) > 0:
            raise src.error(path, "must not be empty")
        return Path(value) if tp is Path else value
    if origin in (tuple, list):
        if not isinstance(value, list):
            raise src.error(path, f"expected {_type_name(tp)}, got {value!r}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise src.error(path, f"expected {_type_name(tp)}, got {len(value)}")
            item_types = list(args)
        else:
            item_types = [args[0] if args else Any] * len(value)
        _check_len(value, meta, path, src)
        item_meta = {k: v for k, v in meta.items() if k in ("min", "max", "gt", "whole")}
        items = [convert(t, v, path + (i,), src, item_meta)
                 for i, (t, v) in enumerate(zip(item_types, value))]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise src.error(path, f"expected a mapping, got {value!r}")
        args = typing.get_args(tp)
        vt = args[1] if args else Any
        _check_len(value, meta, path, src)
        return {str(k): convert(vt, v, path + (str(k),), src) for k, v in value.items()}
    raise TypeError(f"unsupported config type {tp!r} at {format_path(path)}")


def parse(cls: type[T], data: Any, src: Source, path: KeyPath = ()) -> T:
    """Build the dataclass ``cls`` from a raw mapping; unknown keys are errors.

    Args:
        cls: a dataclass (frozen by convention) describing the section.
        data: the raw value from YAML (``None`` counts as an empty mapping).
        src: where the data came from, for messages.
        path: the key path of ``data`` inside the file.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise src.error(path, f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)  # type: ignore[arg-type]
              if f.init and not f.metadata.get("internal")}
    unknown = [k for k in data if k not in fields]
    if unknown:
        known = ", ".join(sorted(fields)) or "none"
        raise src.error(path + (unknown[0],), f"unknown key (known keys: {known})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = convert(hints[name], data[name], path + (name,), src, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise src.error(path, f"missing required key {name!r} ({_type_name(hints[name])})")
    try:
        obj = cls(**kwargs)
    except (ValueError, TypeError) as err:
        raise src.error(path, str(err)) from err
    check = getattr(obj, "validate", None)
    if callable(check):
        try:
            check()
        except ValueError as err:
            raise src.error(path, str(err)) from err
    return obj


def to_plain(obj: Any) -> Any:
    """Plain data (dicts, lists, numbers, strings) of a config object: the inverse of
    :func:`parse` (fields marked ``internal`` are left out)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.metadata.get("internal")}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def check_fields(obj: Any) -> None:
    """Check a dataclass built in code (not from YAML) against the same rules: every float
    finite, every number and sequence within its field's ``min``/``gt``/``max``/``min_len``/
    ``max_len``. Raises ``ValueError`` naming the field (for ``__post_init__``)."""
    src = Source(name=type(obj).__name__)
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        meta = f.metadata
        items = list(v) if isinstance(v, (tuple, list)) else [v]
        if isinstance(v, (tuple, list)):
            _check_len(v, meta, (f.name,), src)
        for x in items:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                continue
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"{f.name}: must be finite, got {x}")
            try:
                _check_range(x, meta, (f.name,), src)
            except ConfigError as err:
                raise ValueError(str(err).split(": ", 1)[1]) from None


def replace_given(obj: T, **changes: Any) -> T:
    """``obj`` (a config dataclass) with those of ``changes`` that are not ``None``, checked
    again by its ``__post_init__``: for functions that take a config and, for older callers,
    keyword arguments set over it. A value out of range is a :class:`ConfigError` naming the
    field."""
    given = {k: v for k, v in changes.items() if v is not None}
    if not given:
        return obj
    try:
        return dataclasses.replace(obj, **given)  # type: ignore[type-var]
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{type(obj).__name__}: {err}") from err


def parse_mapping(cls: type[T], data: Mapping[str, Any] | None, name: str = "<params>") -> T:
    """Parse a plain mapping (no file): for code and tests that build configs directly."""
    return parse(cls, dict(data or {}), Source(name=name))
