"""The package's modules stay a size one can read: none over 600 lines unless its docstring says
why ("Over 600 lines, on purpose: ...")."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "youbotloc"
MAX_LINES = 600
REASON = "Over 600 lines, on purpose:"


def test_no_module_over_600_lines_without_its_reason() -> None:
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        lines = text.count("\n")
        doc = ast.get_docstring(ast.parse(text)) or ""
        if lines > MAX_LINES and REASON not in doc:
            long.append(f"{path.relative_to(PACKAGE.parent)}: {lines} lines")
    assert not long, (f"modules over {MAX_LINES} lines: split them, or say why in the module "
                      f"docstring ({REASON!r}):\n  " + "\n  ".join(long))


def test_a_reason_is_only_written_where_it_is_needed() -> None:
    stale = [str(p.relative_to(PACKAGE.parent)) for p in sorted(PACKAGE.rglob("*.py"))
             if REASON in (ast.get_docstring(ast.parse(p.read_text(encoding="utf-8"))) or "")
             and p.read_text(encoding="utf-8").count("\n") <= MAX_LINES]
    assert not stale, f"under {MAX_LINES} lines now: take the reason out of {stale}"
