"""The package's modules and functions stay a size one can read: no module over 600 lines unless
its docstring says why ("Over 600 lines, on purpose: ..."), no function over 80 lines unless a
``# long:`` comment beside its def says why."""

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


MAX_FUNCTION_LINES = 80
LONG = "# long:"
#: functions over the limit that another change is taking apart, each with who and why; an
#: entry that is no longer over the limit fails (take it out)
LONG_ALLOWED: set[str] = set()


def _functions(path: Path) -> list[tuple[str, int, int, int]]:
    """``(qualified name, first line incl. decorators, def line, length)`` of every function."""
    out: list[tuple[str, int, int, int]] = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                end = child.end_lineno or child.lineno
                out.append((prefix + child.name, first, child.lineno, end - first + 1))
                walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(ast.parse(path.read_text(encoding="utf-8")), "")
    return out


def _long_functions() -> dict[str, bool]:
    """Every function over the limit -> whether a ``# long:`` reason stands beside its def (on
    the def line, or the line above it or above its decorators)."""
    out: dict[str, bool] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = path.read_text(encoding="utf-8").splitlines()
        for name, first, def_line, length in _functions(path):
            if length <= MAX_FUNCTION_LINES:
                continue
            beside = [lines[def_line - 1], lines[def_line - 2] if def_line > 1 else "",
                      lines[first - 2] if first > 1 else ""]
            key = f"{path.relative_to(PACKAGE.parent).as_posix()}:{name}"
            out[key] = any(LONG in line for line in beside)
    return out


def test_no_function_over_80_lines_without_its_reason() -> None:
    missing = sorted(k for k, has in _long_functions().items()
                     if not has and k not in LONG_ALLOWED)
    assert not missing, (f"functions over {MAX_FUNCTION_LINES} lines: split them into named "
                         f"steps, or say why with a {LONG!r} comment beside the def:\n  "
                         + "\n  ".join(missing))


def test_the_long_function_allow_list_is_current() -> None:
    stale = sorted(LONG_ALLOWED - set(_long_functions()))
    assert not stale, f"no longer over {MAX_FUNCTION_LINES} lines: take {stale} off LONG_ALLOWED"


def test_the_function_length_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"        x{i} = {i}" for i in range(85))
    (tmp_path / "m.py").write_text(f"class K:\n    @staticmethod\n    def f():\n{body}\n"
                                   "def g():\n    pass\n", encoding="utf-8")
    found = {name: length for name, _, _, length in _functions(tmp_path / "m.py")}
    assert found == {"K.f": 87, "g": 2}  # decorator + def + 85 lines; def + pass
