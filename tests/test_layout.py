"""The package's shape: its imports point one way (from the command line down to the core),
never in circles and never from inside a function; and nothing in it looks outside the
package by path."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "shiftstack"

#: Each layer may import its own and the layers below it. Subpackages of one layer may
#: import each other, as long as no circle forms.
LAYERS = {
    "_core": 0, "errors": 0,
    "core": 1,
    "io": 2,
    "render": 3,
    "outofcore": 4,
    "preview": 5, "until": 5, "viewer": 5, "distributed": 5, "evaluation": 5, "bench": 5,
    "cli": 6, "__main__": 6,
}


def _modules() -> dict[str, Path]:
    mods = {}
    for p in PACKAGE.rglob("*.py"):
        parts = ["shiftstack", *p.relative_to(PACKAGE).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = p
    mods["shiftstack._core"] = PACKAGE / "_core.pyi"  # the compiled core, by its stub
    return mods


MODULES = _modules()


def _resolve(importer: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The shiftstack modules an import statement names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "shiftstack"]
    if node.level:
        is_package = MODULES[importer].name == "__init__.py"
        base = importer.split(".")
        base = base[: len(base) - node.level + (1 if is_package else 0)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] != "shiftstack":
        return []
    named = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in MODULES]
    return named or [target]


def _imports() -> tuple[dict[str, set[str]], list[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    inside_functions = []
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for node in ast.walk(fn):
                    if isinstance(node, (ast.Import, ast.ImportFrom)) and _resolve(mod, node):
                        inside_functions.append(f"{mod}.{fn.name}")
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[mod].update(t for t in _resolve(mod, node) if t != mod)
    return graph, inside_functions


def _layer(mod: str) -> int | None:
    parts = mod.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def test_every_module_has_a_layer():
    assert [m for m in MODULES if m != "shiftstack" and _layer(m) is None] == []


def _upward(graph: dict[str, set[str]]) -> list[str]:
    return [f"{a} -> {b}" for a, targets in graph.items() for b in targets
            if a != "shiftstack" and b != "shiftstack" and _layer(b) > _layer(a)]


def _cycles(graph: dict[str, set[str]]) -> list[str]:
    state: dict[str, int] = {}
    found = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                found.append(" -> ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return found


def test_imports_point_down():
    assert _upward(_imports()[0]) == []


def test_nothing_imports_the_public_facade():
    """`shiftstack/__init__.py` re-exports the public API; the package's own modules import
    what they use from where it lives."""
    graph, _ = _imports()
    assert [a for a, targets in graph.items() if "shiftstack" in targets] == []


def test_the_import_graph_has_no_cycle():
    assert _cycles(_imports()[0]) == []


def test_the_checks_catch_an_upward_import_and_a_cycle():
    graph, _ = _imports()
    graph["shiftstack.core.stack"].add("shiftstack.cli.render")
    graph["shiftstack.io.exr"].add("shiftstack.io.stackdir")
    assert _upward(graph) == ["shiftstack.core.stack -> shiftstack.cli.render"]
    assert any("shiftstack.io.exr -> shiftstack.io.stackdir" in c for c in _cycles(graph))


def test_no_import_of_the_package_inside_a_function():
    """Imports inside functions are kept for optional heavy dependencies (mitsuba, dask,
    bpy, scikit-image, ...), never for the package's own modules."""
    _, inside = _imports()
    assert inside == []


def test_the_package_does_not_look_outside_itself():
    """An installed wheel has no parents to climb: no `parents[N]`, no `..` out of the
    package by path."""
    pattern = re.compile(r"parents\[\d\]|\.parent\.parent|\"\.\./|'\.\./")
    hits = [f"{p.relative_to(PACKAGE)}:{i}" for p in PACKAGE.rglob("*.py")
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if pattern.search(line)]
    assert hits == []
