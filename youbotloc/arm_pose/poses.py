"""Named arm poses: look-up, distances, and saving a pose into the set-up file.

Saving edits the YAML file with ruamel.yaml's round-trip mode, so comments, key order, quoting
and layout survive; only the one pose entry changes. The new text is parsed as a youbotloc
config before it replaces the file (atomically), so a failed save leaves the file as it was.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from youbotloc.config import DEFAULT_POSES, loads_config
from youbotloc.errors import ConfigError, UsageError
from youbotloc.files import atomic_path

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]{0,63}$")
#: digits kept when a pose is written (1e-6 rad is far below a joint's encoder resolution).
DECIMALS = 6


@dataclass(frozen=True)
class PoseDistance:
    """How far joint angles are from a named pose."""

    name: str
    max_abs_rad: float
    norm_rad: float
    worst_joint: int


def get_pose(poses: Mapping[str, Sequence[float]], name: str) -> tuple[float, ...]:
    """The pose called ``name``; an unknown name is a :class:`UsageError` listing the known."""
    if name not in poses:
        known = ", ".join(sorted(poses)) or "none"
        raise UsageError(f"no arm pose named {name!r} in the config (known: {known})")
    return tuple(float(x) for x in poses[name])


def distances(q: Sequence[float], poses: Mapping[str, Sequence[float]]) -> list[PoseDistance]:
    """Distance from ``q`` to every named pose, nearest first."""
    out = []
    for name, p in poses.items():
        diffs = [float(a) - float(b) for a, b in zip(q, p)]
        worst = max(range(len(diffs)), key=lambda j: abs(diffs[j]))
        out.append(PoseDistance(name, abs(diffs[worst]), math.sqrt(sum(d * d for d in diffs)),
                                worst))
    out.sort(key=lambda d: d.max_abs_rad)
    return out


def check_name(name: str) -> str:
    """A pose name must be a short identifier (letters, digits, ``_ . -``)."""
    if not _NAME.match(name):
        raise UsageError(f"pose name {name!r} is not valid: use letters, digits, '_', '.', '-' "
                         "and start with a letter or '_'")
    return name


def _yaml():  # type: ignore[no-untyped-def]
    from ruamel.yaml import YAML
    yaml = YAML(typ="rt")
    yaml.preserve_quotes = True
    yaml.width = 4096
    return yaml


_KEY_LINE = re.compile(r"^( *)[^\s#-][^#]*:\s*(#.*)?$")
_ITEM_LINE = re.compile(r"^( *)- ")
_CONTENT_LINE = re.compile(r"^( *)[^\s#]")


def guess_indent(text: str) -> tuple[int, int]:
    """The file's mapping indent and the offset of ``-`` under a key (defaults 2 and 0)."""
    mapping: int | None = None
    offset: int | None = None
    parent: int | None = None  # indent of the last "key:" line with nothing after the colon
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        item = _ITEM_LINE.match(line)
        content = _CONTENT_LINE.match(line)
        if parent is not None:
            m = item or content
            indent = len(m.group(1)) if m is not None else 0
            if item and offset is None and indent >= parent:
                offset = indent - parent
            elif not item and mapping is None and indent > parent:
                mapping = indent - parent
        key = _KEY_LINE.match(line)
        parent = len(key.group(1)) if key else None
        if mapping is not None and offset is not None:
            break
    return mapping or 2, offset or 0


def _flow_seq(values: Sequence[float]):  # type: ignore[no-untyped-def]
    from ruamel.yaml.comments import CommentedSeq
    seq = CommentedSeq([round(float(v), DECIMALS) for v in values])
    seq.fa.set_flow_style()
    return seq


def save_pose(path: str | Path, name: str, q: Sequence[float], *,
              overwrite: bool = False) -> tuple[float, ...] | None:
    """Store ``q`` as ``arm_poses.<name>`` in the YAML file at ``path``.

    Keeps the file's comments and layout. When the file has no ``arm_poses:`` section, one is
    added with the built-in poses plus the new one (so ``viewing`` stays defined).

    Args:
        path: the set-up file (must exist).
        name: the pose name.
        q: five joint angles, radians.
        overwrite: replace a pose that already has this name.

    Returns:
        The previous angles of the pose when it was replaced, else ``None``.

    Raises:
        UsageError: bad name, existing pose without ``overwrite``.
        ConfigError: the file is missing, not valid YAML, or would not be a valid config.
    """
    check_name(name)
    values = [float(v) for v in q]
    if len(values) != 5 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"a pose needs 5 finite joint angles, got {values}")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ConfigError(f"{p}: config file not found") from err
    except OSError as err:
        raise ConfigError(f"{p}: cannot read config file: {err}") from err
    loads_config(text, str(p))  # the file must be valid before we touch it
    yaml = _yaml()
    try:
        doc = yaml.load(text)
    except Exception as err:  # ruamel raises its own YAMLError tree
        raise ConfigError(f"{p}: not valid YAML: {err}") from err
    mapping_indent, dash_offset = guess_indent(text)
    yaml.indent(mapping=mapping_indent, sequence=dash_offset + 2, offset=dash_offset)
    from ruamel.yaml.comments import CommentedMap
    if doc is None:
        doc = CommentedMap()
    if not isinstance(doc, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    poses: Any = doc.get("arm_poses")
    previous: tuple[float, ...] | None = None
    if poses is None:
        poses = CommentedMap()
        for default_name, default_q in DEFAULT_POSES.items():
            poses[default_name] = _flow_seq(default_q)
        doc["arm_poses"] = poses
    elif not isinstance(poses, dict):
        raise ConfigError(f"{p}: arm_poses: expected a mapping")
    elif name in poses:
        if not overwrite:
            raise UsageError(f"arm pose {name!r} already exists in {p}; pass --force to "
                             "replace it")
        previous = tuple(float(x) for x in poses[name])
    if name in poses and hasattr(poses[name], "__setitem__") and len(poses[name]) == 5:
        seq = poses[name]  # keep the entry's own style (flow or block, its comments)
        for i, v in enumerate(values):
            seq[i] = round(v, DECIMALS)
    else:
        poses[name] = _flow_seq(values)
    buf = io.StringIO()
    yaml.dump(doc, buf)
    new_text = buf.getvalue()
    loads_config(new_text, str(p))  # refuse to write a file youbotloc could not read back
    _atomic_write(p, new_text)
    return previous


def _atomic_write(path: Path, text: str) -> None:
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    with atomic_path(path, mode=mode) as tmp:
        tmp.write_text(text, encoding="utf-8")
