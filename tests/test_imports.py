"""The package's import graph, read from the source with ``ast`` (nothing is imported).

* No two modules import each other, directly or round a loop, counting the imports inside
  functions and under ``TYPE_CHECKING`` too: a loop hidden in a function is a loop.
* An import of one of the package's own modules sits at the top of its module, unless it keeps
  an optional or heavy dependency out of a module that does not need it when imported: those
  are listed in :data:`LAZY` with their reason, and each reason is checked against the code.
  A CLI command module may import its command's implementation inside the function that runs
  the command, where building the parser does not load it anyway (``youbotloc --help`` stays
  light: ``tests/cli/test_main.py`` checks that no torch or cv2 is loaded).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "youbotloc"

#: third-party packages too heavy, or too optional, to import where they are not used
HEAVY = {
    "torch": "the [torch] extra; seconds to import",
    "onnx": "the [onnx] extra",
    "onnxruntime": "the [onnx] extra",
    "matplotlib": "the [plot] extra",
    "rosbags": "the [bag] extra",
    "mcap": "the [bag] extra",
    "pysoem": "the [ethercat] extra",
    "rclpy": "ROS 2, installed apart",
    "foxglove": "the [viewer] extra",
    "efficientnet_lite_pytorch": "the [pretrained] extra",
    "cv2": "a dependency, but a tenth of a second and 100 MB: kept out of the CLI's parser, "
           "doctor and the model file's metadata reader",
}

#: (importing module, imported module) -> why the import stays inside a function; the first
#: word names the heavy package it keeps out (checked: the imported module brings it, the
#: importing module does not import it at its top)
LAZY = {
    ("youbotloc.model.io", "youbotloc.model.nets"):
        "torch: the model file's metadata (ModelMeta, read_meta, read_onnx) is read without "
        "torch, by the runtime on onnxruntime and by doctor",
    ("youbotloc.model.train", "youbotloc.model.nets"):
        "torch: the training module is imported by the CLI and the demo before a run starts "
        "(for TrainResult, fit_input_size); only a run needs torch",
    ("youbotloc.infer.doctor", "youbotloc.infer.backends"):
        "cv2: youbotloc doctor reads the model file's metadata first and loads the backend "
        "only to run it",
    ("youbotloc.localize.doctor", "youbotloc.localize.localizer"):
        "cv2: the map check is imported by the runtime's doctor, which builds the CLI's parser",
    ("youbotloc.localize.mapfile", "youbotloc.localize.features"):
        "cv2: the map file's header and arrays are checked without OpenCV; only the "
        "descriptor kinds' sizes come from the feature module",
    ("youbotloc.evaluate.views", "youbotloc.views.writer"):
        "foxglove: evaluate runs without the viewer extra (evaluation.mcap is then skipped "
        "with a warning); the SDK's writer only when the file is written",
    ("youbotloc.sim.doctor", "youbotloc.sim.world"):
        "cv2: the sim's doctor checks are imported with the sim plugins' hooks; the world "
        "(textures, rendering) only when they run",
}


@dataclass
class Module:
    name: str
    path: Path
    #: own modules imported at import time (top level, class bodies, try blocks)
    top: set[str] = field(default_factory=set)
    #: first names of the third-party packages imported at import time
    top_external: set[str] = field(default_factory=set)
    #: every own module imported anywhere, with the line: (target, line)
    every: list[tuple[str, int]] = field(default_factory=list)
    #: own modules imported inside a function: (target, line, function)
    in_functions: list[tuple[str, int, str]] = field(default_factory=list)


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return ((isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
            or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


@cache
def modules() -> dict[str, Module]:
    """Every module of the package with its imports."""
    found = {_module_name(p): Module(_module_name(p), p) for p in sorted(PACKAGE.rglob("*.py"))}

    def owner(name: str) -> str | None:
        while name and name not in found:
            name = name.rpartition(".")[0]
        return name or None

    def targets(mod: Module, node: ast.Import | ast.ImportFrom) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            pkg = mod.name.split(".")
            if mod.path.name != "__init__.py":
                pkg = pkg[:-1]
            pkg = pkg[:len(pkg) - (node.level - 1)]
            base = ".".join([*pkg, base] if base else pkg)
        # ``from pkg import sub`` imports the module pkg.sub
        return [f"{base}.{a.name}" if f"{base}.{a.name}" in found else base for a in node.names]

    for mod in found.values():
        def visit(node: ast.AST, function: str | None, type_only: bool, mod: Module = mod) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    visit(child, child.name if function is None else f"{function}.{child.name}",
                          type_only)
                elif isinstance(child, ast.If) and _is_type_checking(child.test):
                    visit(child, function, True)
                elif isinstance(child, (ast.Import, ast.ImportFrom)):
                    for target in targets(mod, child):
                        own = owner(target) if target.split(".")[0] == "youbotloc" else None
                        if own is None:
                            if function is None and not type_only and not (
                                    isinstance(child, ast.ImportFrom) and child.level):
                                mod.top_external.add(target.split(".")[0])
                            continue
                        if own == mod.name:
                            continue
                        mod.every.append((own, child.lineno))
                        if function is not None:
                            mod.in_functions.append((own, child.lineno, function))
                        elif not type_only:
                            mod.top.add(own)
                else:
                    visit(child, function, type_only)
        visit(ast.parse(mod.path.read_text(encoding="utf-8")), None, False)
    return found


def loaded_with(name: str, seen: set[str] | None = None) -> set[str]:
    """The own modules that importing ``name`` runs: its packages and its top-level imports,
    transitively."""
    mods = modules()
    seen = set() if seen is None else seen
    if name in seen:
        return seen
    seen.add(name)
    parts = name.split(".")
    for i in range(1, len(parts)):
        if ".".join(parts[:i]) in mods:
            loaded_with(".".join(parts[:i]), seen)
    for target in mods[name].top:
        loaded_with(target, seen)
    return seen


def heavy_with(name: str) -> set[str]:
    """The :data:`HEAVY` packages that importing ``name`` imports."""
    mods = modules()
    return {ext for m in loaded_with(name) for ext in mods[m].top_external} & set(HEAVY)


def parser_loads() -> set[str]:
    """What building the CLI's parser imports: the CLI package and every command module."""
    seen: set[str] = set()
    for name in modules():
        if name == "youbotloc.cli" or name.startswith("youbotloc.cli."):
            loaded_with(name, seen)
    return seen


def _where(mod: Module, line: int) -> str:
    return f"{mod.path.relative_to(PACKAGE.parent)}:{line}"


def test_the_analysis_sees_the_package() -> None:
    mods = modules()
    assert "youbotloc.evaluate.model" in mods and "youbotloc.cli" in mods
    assert "youbotloc.model.nets" in {t for t, _l, _f in mods["youbotloc.model.io"].in_functions}
    assert "torch" in heavy_with("youbotloc.model.nets")
    assert not heavy_with("youbotloc.model.io")
    assert "youbotloc.cli.common" in parser_loads()


def test_no_import_loop_not_even_inside_functions() -> None:
    mods = modules()
    edges: dict[str, set[str]] = defaultdict(set)
    for mod in mods.values():
        for target, _line in mod.every:
            edges[mod.name].add(target)
    # Tarjan's strongly connected components, iteratively
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    loops: list[list[str]] = []
    for root in sorted(mods):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    loops.append(sorted(comp))
    described = []
    for comp in loops:
        arrows = [f"{_where(mods[a], line)} {a} -> {t}" for a in comp
                  for t, line in mods[a].every if t in comp]
        described.append("\n  ".join(arrows))
    assert not loops, "import loops (break each: move the shared part down):\n  " + \
        "\n\n  ".join(described)


def test_function_level_imports_only_where_listed() -> None:
    mods = modules()
    parser = parser_loads()
    wrong = []
    for mod in mods.values():
        for target, line, function in mod.in_functions:
            if (mod.name, target) in LAZY:
                continue
            if mod.name.startswith("youbotloc.cli.") and target not in parser:
                continue  # a command's implementation, loaded when the command runs
            wrong.append(f"{_where(mod, line)}: {function}() imports {target}")
    assert not wrong, ("imports of the package's own modules inside functions: move them to the "
                       "top of the module, or, where one keeps an optional or heavy dependency "
                       "out, list it in LAZY with its reason:\n  " + "\n  ".join(wrong))


def test_each_listed_lazy_import_is_there_and_keeps_its_dependency_out() -> None:
    mods = modules()
    for (importer, target), reason in LAZY.items():
        assert importer in mods and target in mods, (importer, target)
        assert target in {t for t, _l, _f in mods[importer].in_functions}, \
            f"{importer} no longer imports {target} inside a function: remove it from LAZY"
        dep = reason.split(":")[0]
        assert dep in HEAVY, f"LAZY[{importer}, {target}]: the reason must start with the " \
            f"package it keeps out ({', '.join(HEAVY)})"
        assert dep in heavy_with(target), f"{target} does not import {dep}: import it at the " \
            f"top of {importer}"
        assert dep not in heavy_with(importer), f"{importer} imports {dep} anyway: import " \
            f"{target} at its top"
